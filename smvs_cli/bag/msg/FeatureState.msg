# smvs_msgs/msg/FeatureState: one control step of a visual servo beyond the paper's PBVS with
# a fixed u+ (IBVS features or an adaptive switching gain, docs/beyond.md), on /servo/features
# in place of /servo/state: ServoState's fields, the feature vectors nf values wide, the
# switching gain per component and the pose error of the servoed frame.
std_msgs/Header header
string controller
string jacobian
# velocity | acceleration | jerk: the joint quantity the law commands
string command_kind
# pbvs | ibvs
string features
# eye-in-hand | eye-to-hand
string mount
# fixed | adaptive
string gain_kind
# the features, their reference and the error the law regulates, nf values each:
# PBVS [c*t_c (m, 3 values), theta-u (rad, 3 values)] (nf = 6); IBVS the normalized image
# coordinates (x_1, y_1, ..., x_n, y_n) of the target's n points (nf = 2 n)
float64[] s
float64[] s_ref
float64[] e
float64[] ed
float64[] edd
# constraint function (sliding variable) phi, nf values
float64[] phi
# switching gain per component of phi, nf values (fixed: u+ everywhere; continuous law: 0)
float64[] gain
# pose error of the servoed frame [c*t_c (m), theta-u (rad)] (PBVS: equal to e)
float64[6] pose_e
# commanded signal: rad/s, rad/s^2 or rad/s^3 after command_kind
float64[6] command
# its integral, the joint quantity the law shapes: q (velocity), qd (acceleration), qdd (jerk)
float64[6] command_integral
float64[6] qdd
