# Simulated tracking task (Sec 10.1), conventions §5.
task: tracking
robot: kr6r900sixx
camera: sim
target: sim_square
ts_s: 0.001
duration_s: 10.0
q0_rad: [0.0, 0.17, -1.22, 0.0, -0.52, -1.57]
# Refine q0 by Newton steps so that e(0) = 0 (the printed q0 is rounded).
refine_q0: true
# Desired pose of the object in the desired camera frame, compact notation.
cstar_M_o: [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
trajectory:
  kind: ellipse
gains:
  ka: 0.4
  kj2: 0.4
  kj1: null           # null: 3 sqrt(kj2) (damping ratio 1.5)
u_plus:
  pinv: 0.5
  transpose: 2.0
  dls: 0.5
  adjsat: 0.5
  svd: 0.5
controller: smc-acc
jacobian: pinv
jacobian_params:
  dls_lambda: 0.001
  adjsat_epsilon: 1.0e+12
  svd_tol: 1.0e-6
# Initial state: "rest" (qd = qdd = 0) or "sliding" (start on the sliding surface).
initial_state: rest
errors: {}
# Where the low-level error ce acts: robot = on the joint velocity (59) the robot executes for
# smc-acc/cont-vel/smc-vel, on the joint acceleration (60) for smc-jerk/cont-acc (an SMC
# command is integrated to that level first, Sec 3.3); command = on each law's own commanded
# signal (conventions §6).
ce_level: robot
# Beyond the paper (docs/beyond.md); these values are the paper's task.
# Visual features: pbvs (58), or ibvs (normalized image coordinates of the target's points;
# points: 4 = 8 features, 3 = the first three, 6 features; depth of L_s: current | desired).
features: pbvs
ibvs:
  points: 4
  depth: current
# Camera mount: eye-in-hand (the paper's) or eye-to-hand (a fixed camera, the target on the
# flange). camera_pose (F_M_C) null: 0.5 m in front of the target's desired pose at t = 0,
# looking back at it; target_on_flange (eMo) null: where the eye-in-hand camera sits, inv(cMe).
mount: eye-in-hand
eye_to_hand:
  camera_pose: null
  target_on_flange: null
# Switching gain u+: fixed (u_plus above) or adaptive (Plestan et al. 2010, per component of
# phi: dK/dt = kbar |phi_i| sign(|phi_i| - epsilon) while K_i > mu, else mu; k0 null: u_plus).
switching_gain:
  kind: fixed
  k0: null
  kbar: 10000.0
  epsilon: 1.0e-4
  mu: 0.01
