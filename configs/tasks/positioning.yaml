# Simulated positioning task (Sec 9.1), conventions §5.
task: positioning
robot: kr6r900sixx
camera: sim
target: sim_square
ts_s: 0.001
# About five time constants of Ka = 5: ||e|| decays to below 1 %.
duration_s: 25.0
q0_rad: [0.0, -0.82, 0.79, -0.35, -1.57, -2.09]
refine_q0: false
cstar_M_o: [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
trajectory:
  kind: static
  # The target sits 0.5 m along the optical axis of the desired camera pose F_M_C*
  # (conventions §5: the printed object pose is impossible).
  desired_camera_pose: [0.624, 0.001, 0.377, 3.141592653589793, 0.0, 1.5707963267948966]
gains:
  ka: 5.0
  kj2: 5.0
  kj1: null
u_plus:
  pinv: 1.0
  transpose: 3.0
  dls: 1.0
  adjsat: 1.0
  svd: 1.0
controller: smc-acc
jacobian: pinv
jacobian_params:
  dls_lambda: 0.001
  adjsat_epsilon: 1.0e+12
  svd_tol: 1.0e-6
initial_state: sliding
errors: {}
# Where the low-level error ce acts: robot = on the joint velocity (59) the robot executes for
# smc-acc/cont-vel/smc-vel, on the joint acceleration (60) for smc-jerk/cont-acc (an SMC
# command is integrated to that level first, Sec 3.3); command = on each law's own commanded
# signal (conventions §6).
ce_level: robot
