# One planned target after the session: where it was burnt and how far from the target.
std_msgs/Header header
int32 target_id
bool burnt
geometry_msgs/Point target   # metres, frame asap
geometry_msgs/Point burn     # metres, frame asap (zeros when not burnt)
float64 error_um             # from the simulator's truth or the tracker's record; -1 when not burnt
float64 image_error_um       # from the post-operative image; -1 when not found
