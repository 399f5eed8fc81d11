# The cell's monitor (Sec 11.1 v): a 24-inch 16:10 panel, 1920 x 1200 px, whose visible area
# is the target config's screen_size_m (0.52 x 0.32 m). Measure yours with a ruler, or with
# the calibration bar of `smvs target show` (key C), and put the numbers here.
name: 24-inch 16:10 monitor
width_mm: 518.4
height_mm: 324.0
width_px: 1920
height_px: 1200
