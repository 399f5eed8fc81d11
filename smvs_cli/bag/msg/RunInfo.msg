# smvs_msgs/msg/RunInfo: how a log was made, published once at the start.
std_msgs/Header header
string software_version
string command_line
# a short human label, e.g. "smc-acc pinv ce=0.2"
string label
# the full resolved configuration as JSON (task config, law, gains, u+, camera, target)
string config_json
# the simulator's run summary as JSON (same keys as `smvs simulate --summary-json`), or "{}"
string summary_json
