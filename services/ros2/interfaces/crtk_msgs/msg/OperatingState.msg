# The CRTK robot state (collaborative-robotics/crtk_msgs, field for field, so the type hash matches):
# state is DISABLED, ENABLED, PAUSED or FAULT; is_busy while a motion program runs.
std_msgs/Header header
string state
bool is_homed
bool is_busy
