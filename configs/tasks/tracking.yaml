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
