# Four markers shown on a screen in the real experiment (Sec 11.1 v): a square of 0.17 m side.
name: screen square 0.17 m
points_m:
  - [-0.085, -0.085, 0.0]
  - [0.085, -0.085, 0.0]
  - [0.085, 0.085, 0.0]
  - [-0.085, 0.085, 0.0]
dot_diameter_m: 0.025
screen_size_m: [0.52, 0.32]
# dark: dark dots on a light screen; light: light dots on a dark screen (the page draws them
# so); auto: whichever the first detection finds, then kept
polarity: dark
