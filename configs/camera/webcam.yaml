# Camera of the real experiment (Sec 11.1 iv): no distortion.
name: flange webcam
fx_px: 710.1
fy_px: 709.8
u0_px: 310.0
v0_px: 247.0
width_px: 640
height_px: 480
distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
cMe: [0.0, 0.07, -0.05, 0.0, 0.0, -1.5707963267948966]
