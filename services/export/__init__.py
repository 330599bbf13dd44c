"""Recordings as files other tools read: Foxglove MCAP (JSON views, the 3D scene) and ROS 2 MCAP (CDR)."""
