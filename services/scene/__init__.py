"""The rig as the outside tools see it: the 3D scene (frames, cameras, surface, targets, burns) and the
conversions they share (JPEG frames, the JSON view). The ROS 2 mapping, the Foxglove bridge, the
exports and the web view build on it; it imports none of them."""
