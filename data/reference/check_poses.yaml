# Forward-kinematics check values (conventions §2). q is the paper's q(0), rounded to 0.01 rad
# as printed; F_M_E is our model's flange pose in F (compact notation, m and rad); `paper` is
# what the paper prints (residuals of a few mm / mrad are the rounding of q).
- name: positioning q(0), Sec 9.1 iii
  q_rad: [0.0, -0.82, 0.79, -0.35, -1.57, -2.09]
  F_M_E: [0.752, 0.0274, 0.5616, -2.7915, -0.0274, 2.1003]
  paper: [0.755, 0.027, 0.564, -2.7923, -0.0250, 2.1038]
- name: tracking q(0), Sec 10.1 ii
  q_rad: [0.0, 0.17, -1.22, 0.0, -0.52, -1.57]
  F_M_E: [0.6521, 0.0, 0.6322, 3.141592653589793, 0.0008, 1.5700]
  paper: [0.652, 0.0, 0.63, 3.141592653589793, 0.0, 1.5707963267948966]
