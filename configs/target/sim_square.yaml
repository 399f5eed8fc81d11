# Four markers of the simulations (Sec 9.1 iv), object frame, metres. Order p1..p4.
name: square 0.1 m
points_m:
  - [-0.05, -0.05, 0.0]
  - [0.05, -0.05, 0.0]
  - [0.05, 0.05, 0.0]
  - [-0.05, 0.05, 0.0]
dot_diameter_m: 0.02
screen_size_m: [0.3, 0.3]
