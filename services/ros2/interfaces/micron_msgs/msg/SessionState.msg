# The session's phase and progress.
std_msgs/Header header
string phase           # idle, calibrate, reconstruct, plan, treat, report, done, paused, aborted
string scenario
int32 seed
float64 threshold_um
int32 planned
int32 burnt
float64 running_mean_um  # -1 before the first burn
string detail
