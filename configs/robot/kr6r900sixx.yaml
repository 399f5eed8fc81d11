# KUKA KR6 R900 sixx (Agilus), ceiling-mounted. conventions §2.
# Standard DH, A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), theta_i = q_i + offset_i.
name: KR6 R900 sixx
dh:
  d_m: [-0.400, 0.0, 0.0, -0.420, 0.0, -0.080]
  a_m: [0.025, -0.455, -0.035, 0.0, 0.0, 0.0]
  alpha_rad: [1.5707963267948966, 0.0, -1.5707963267948966, 1.5707963267948966, -1.5707963267948966, 3.141592653589793]
  offset_rad: [0.0, 3.141592653589793, -1.5707963267948966, 0.0, 0.0, 0.0]
# Frame F is a pure translation Tz(base_height_m) above DH frame 0.
base_height_m: 1.417
limits:
  # From the ROS-Industrial URDF (kuka_kr6_support, kr6r900sixx_macro.xacro).
  q_min_deg: [-170.0, -190.0, -120.0, -185.0, -120.0, -350.0]
  q_max_deg: [170.0, 45.0, 156.0, 185.0, 120.0, 350.0]
  qd_max_deg_s: [360.0, 300.0, 360.0, 381.0, 388.0, 615.0]
  # Not in the data sheet: a conservative bound for commanded motion (used by the RSI server).
  qdd_max_deg_s2: [720.0, 600.0, 720.0, 760.0, 780.0, 1230.0]
