"""From the left image's 2D localisation to the eye's 3D rigid motion, without ICP (paper eqs. 6-11).

Pure numpy/OpenCV. Per frame k, with TR_2d^k the left image's pose against the map (map -> image):

- eq. 6:  the left vessel points p_vL are carried to the right image by the plane's homography H;
- eq. 7:  both are triangulated with the camera matrices M_L, M_R: the 3D vessel map P_v^k;
- eq. 8:  the backward local transform (TR_2d_local^k)^-1 = TR_2d^(k-1) (TR_2d^k)^-1;
- eq. 9:  it carries this frame's left points to where they were in frame k-1;
- eq. 10: those are lifted the same way (H, triangulation) to P_v^(k-1), and the rigid transform
          with P_v^k = TR_3d_local^k P_v^(k-1) is solved in closed form (Kabsch, SVD): the points
          correspond by construction, so no point-cloud matching is needed;
- eq. 11: TR_3d^k = TR_3d_local^k TR_3d^(k-1), cascaded from the identity at the reference (the plan).

TR_3d maps ASAP points of the eye at the reference time to where they are now, which is what the
controller applies to the planned targets.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.geometry.camera import triangulate      # eq. 7
from services.geometry.plane import apply_homography   # eq. 6


def kabsch(P_from: np.ndarray, P_to: np.ndarray) -> np.ndarray:
    """eq. 10: the 4x4 rigid transform T minimising |P_to - T P_from| (points (N, 3) in correspondence)."""
    a, b = np.asarray(P_from, np.float64), np.asarray(P_to, np.float64)
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])  # a rotation, never a reflection
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    T = np.asarray(T, np.float64)
    p = np.asarray(pts, np.float64)
    d = T.shape[0] - 1
    return p @ T[:d, :d].T + T[:d, d]


def orthonormalised(T: np.ndarray) -> np.ndarray:
    """The nearest rigid transform (a long cascade of float products drifts off SO(3) slowly)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


@dataclass(frozen=True)
class StereoGeometry:
    M_left: np.ndarray    # 3x4, px from homogeneous ASAP mm
    M_right: np.ndarray
    H: np.ndarray         # 3x3, left px -> right px on the reconstructed plane

    def lift(self, pl_px: np.ndarray) -> np.ndarray:
        """eqs. 6-7: left vessel points -> 3D vessel map (on the plane)."""
        return triangulate(self.M_left, self.M_right, pl_px, apply_homography(self.H, pl_px))


def local_transform(geom: StereoGeometry, pts_k_px: np.ndarray, TR_prev: np.ndarray, TR_k: np.ndarray) -> np.ndarray:
    """eqs. 8-10: TR_3d_local^k from this frame's left vessel points and the two 2D poses."""
    back = np.asarray(TR_prev, np.float64) @ np.linalg.inv(np.asarray(TR_k, np.float64))  # eq. 8
    pts_prev_px = transform_points(back, pts_k_px)                                       # eq. 9
    return kabsch(geom.lift(pts_prev_px), geom.lift(pts_k_px))                          # eq. 10


class Cascade:
    """eq. 11: the eye's 3D motion since the reference frame, one local transform at a time."""

    def __init__(self) -> None:
        self.T = np.eye(4)
        self.steps = 0

    def reset(self) -> None:
        self.T = np.eye(4)
        self.steps = 0

    def step(self, T_local: np.ndarray) -> np.ndarray:
        self.T = np.asarray(T_local, np.float64) @ self.T
        self.steps += 1
        if self.steps % 100 == 0:
            self.T = orthonormalised(self.T)
        return self.T


def select_points(pts_px: np.ndarray, size_px: tuple[int, int], max_points: int,
                  margin_px: float = 8.0) -> np.ndarray:
    """Up to max_points of pts_px (N, 2) inside the image (evenly thinned, deterministic)."""
    w, h = size_px
    p = np.asarray(pts_px, np.float64).reshape(-1, 2)
    inside = ((p[:, 0] >= margin_px) & (p[:, 0] <= w - 1 - margin_px)
              & (p[:, 1] >= margin_px) & (p[:, 1] <= h - 1 - margin_px))
    p = p[inside]
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(int)]
    return p


__all__ = ["apply_homography", "triangulate", "kabsch", "transform_points", "orthonormalised",
           "StereoGeometry", "local_transform", "Cascade", "select_points"]
