"""The rig as ROS 2 sees it: message types, the mapping from the rig's keys, rmw_zenoh's wire format."""
