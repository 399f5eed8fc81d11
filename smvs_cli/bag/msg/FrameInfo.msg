# smvs_msgs/msg/FrameInfo: the camera frame one control step of a real-time run used.
# header.stamp: system time the frame was captured (the stamp of that step's /servo/state)
std_msgs/Header header
# the frame's number in its source (synthetic camera: the vision step; replay: as saved)
int64 index
# the vision step that processed it
int64 vision_step
# capture to the command computed from it (s)
float64 age_s
# age_s longer than one period Ts
bool late
# the --camera source: synthetic, webcam:N, a device path, video:FILE, folder:DIR
string source
