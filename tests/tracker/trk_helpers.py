"""Helpers for the tracker tests: rendered phantom frames and what the simulator's truth says about them.

The simulator does not export a vessel mask, so the truth mask is derived from its texture: every
left pixel's ray meets the sphere at a fixed world point (the eye only rotates about its centre);
carried into the eye frame with the true pose, that point's texel in the retina albedo is a vessel
where its red albedo is below 0.6, i.e. more than about half vessel (the texture blends the fundus'
red 0.78 toward the vessels' 0.42 by the vessel's coverage).
"""
from __future__ import annotations

import cv2
import numpy as np

from hardware_sim.geometry import ray_sphere_batch
from hardware_sim.world import World
from services.geometry.plane import fit_plane, plane_homography

VESSEL_RED_MAX = 0.60


def step_to_frame(w: World, min_t_s: float = 0.0):
    while True:
        out = w.step()
        if out.frame_due and w.t_s >= min_t_s:
            return out


def sphere_points(w: World, cam_index: int = 0) -> np.ndarray:
    """(H, W, 3) world points each pixel of a camera sees on the phantom (fixed as the eye turns)."""
    cam = w.cameras[cam_index]
    d = cam.pixel_rays()
    s = ray_sphere_batch(cam.C[None, None, :], d, w.eye.centre_w, w.eye.radius_mm)
    return cam.C + d * s[..., None]


def truth_vessel_mask(w: World, cam_index: int = 0) -> np.ndarray:
    """bool (H, W): pixels whose surface point is mostly vessel in the simulator's texture, now."""
    X = sphere_points(w, cam_index)
    T = w.truth().eye_T
    Xe = (X - T[:3, 3]) @ T[:3, :3]
    lvl = w.texture.full
    ji = lvl.tex_from_uv(Xe[..., :2]).astype(np.float32)
    alb = cv2.remap(lvl.albedo, ji[..., 0], ji[..., 1], cv2.INTER_LINEAR)
    return alb[..., 2].astype(np.float32) / 255.0 < VESSEL_RED_MAX


def plane_and_h(w: World):
    """The plane the vision service would fit near the aim point (sphere points within 2 mm) and its H."""
    aim = w.aim_point_mm
    g = np.stack(np.meshgrid(np.linspace(-2, 2, 17), np.linspace(-2, 2, 17)), -1).reshape(-1, 2)
    g = g[np.hypot(g[:, 0], g[:, 1]) <= 2.0]   # a 4 mm disc, like the reconstruction sweep's
    r, c = w.eye.radius_mm, w.eye.centre_w
    x, y = aim[0] + g[:, 0], aim[1] + g[:, 1]
    pts = np.column_stack([x, y, c[2] - np.sqrt(r * r - (x - c[0]) ** 2 - (y - c[1]) ** 2)])
    plane = fit_plane(pts, threshold_mm=0.2)
    tr = w.truth()
    return plane, plane_homography(tr.M_left, tr.M_right, plane)
