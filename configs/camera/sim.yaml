# Camera of the simulations (Sec 9.1 i), intrinsics as printed.
name: simulated pinhole
fx_px: 640.0
fy_px: 480.0
u0_px: 320.0
v0_px: 240.0
width_px: 640
height_px: 480
distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
# cMe in compact notation [x y z alpha gamma theta] (m, rad)
cMe: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
