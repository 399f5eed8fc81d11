# smvs_msgs/msg/ImagePoints: image coordinates of the target's markers (pixels).
std_msgs/Header header
float64[] u
float64[] v
