# The device's answer to a fire command: fired (with the pulse) or refused (with the reasons).
std_msgs/Header header
int32 target_id
bool fired
int32 burn_id          # -1 when refused
int64 pulse_ns
string[] refusals      # interlock reasons when refused
