# The controller's loop as a ROS message (the rig's controller/state key, decimated to ~50 Hz).
std_msgs/Header header
int32 program_id
string kind            # hold, trajectory, treat, stop
string goal_mode       # hold, trajectory, eq12, servo, firing, done or empty
bool done
int32 target_index     # -1: none
int32 burns_done
int32 planned
float64 beam_error_um  # estimated aim error, -1 when unknown
float64 d_tip_mm       # tip to surface along the probe, -1 when unknown
bool armed
geometry_msgs/Point beam    # estimated beam spot, metres, frame asap
geometry_msgs/Point tip     # tip from the pose and the calibrated offset, metres, frame asap
string fault           # why the program stopped early, empty when fine
