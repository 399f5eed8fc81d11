# smvs_msgs/msg/ServoState: one control step of the visual servo (conventions §3 and §4).
# Features and errors are [c*t_c (m, 3 values), theta-u of c*R_c (rad, 3 values)].
std_msgs/Header header
string controller
string jacobian
# velocity | acceleration | jerk: the joint quantity the law commands
string command_kind
float64[6] s
float64[6] s_ref
float64[6] e
float64[6] ed
float64[6] edd
# constraint function (sliding variable) phi
float64[6] phi
# commanded signal: rad/s, rad/s^2 or rad/s^3 after command_kind
float64[6] command
# its integral, the joint quantity the law shapes: q (velocity), qd (acceleration), qdd (jerk)
float64[6] command_integral
float64[6] qdd
# switching gain u+ (0 for a continuous law)
float64 u_plus
