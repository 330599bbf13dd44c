"""Geometry every floor above shares: camera projection and triangulation (camera.py), planes and
the plane-induced homography (plane.py). numpy only; no service imports another for these."""
