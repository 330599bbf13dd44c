"""Surface reconstruction (paper II.C.1): the swept beam spots placed on the probe's ray, for the
RANSAC plane of services.geometry.plane."""
from __future__ import annotations

import numpy as np


def beam_on_probe_ray_mm(M_left: np.ndarray, M_right: np.ndarray, beam_left_px: np.ndarray,
                         beam_right_px: np.ndarray, platform_p_mm: np.ndarray, platform_R: np.ndarray,
                         tip_offset_mm: np.ndarray) -> np.ndarray:
    """Beam spots (N, 3) placed on the probe's ray: the point of tip + s * axis that both images see.

    The beam leaves the tip along the probe, whose ray the ASAP pose and the calibrated offset (eq. 3)
    give to ~15 um. Stereo triangulation (eq. 5) with a 23 mm base at 200 mm has depth errors about
    8x its lateral ones, and the DLT's small projective errors turn them into a tilt across the field
    (0.66 deg measured on a clamped session); along the probe ray, depth comes from the ASAP instead,
    and the images only fix s (the ray is 25 deg off the view axis). s solves the four DLT rows
    (m_i - x_i m_3) . [X; 1] = 0 in least squares, each row scaled by its point's depth.
    """
    xl = np.asarray(beam_left_px, np.float64).reshape(-1, 2)
    xr = np.asarray(beam_right_px, np.float64).reshape(-1, 2)
    p = np.asarray(platform_p_mm, np.float64).reshape(-1, 3)
    R = np.asarray(platform_R, np.float64).reshape(-1, 3, 3)
    off = np.asarray(tip_offset_mm, np.float64).reshape(3)
    if not (len(xl) == len(xr) == len(p) == len(R)):
        raise ValueError(f"beam_left_px, beam_right_px, platform_p_mm, platform_R differ in length: "
                         f"{len(xl)}, {len(xr)}, {len(p)}, {len(R)}")
    tip = p + R @ off                                   # (N, 3)
    axis = R @ (off / np.linalg.norm(off))              # (N, 3)
    tip_h = np.column_stack([tip, np.ones(len(tip))])
    num = np.zeros(len(tip))
    den = np.zeros(len(tip))
    for M, x in ((np.asarray(M_left, np.float64), xl), (np.asarray(M_right, np.float64), xr)):
        depth = np.abs(tip_h @ M[2])
        for i in range(2):
            rows = M[i][None, :] - x[:, i:i + 1] * M[2][None, :]       # (N, 4)
            a = np.sum(rows[:, :3] * axis, axis=1) / depth
            b = -np.sum(rows * tip_h, axis=1) / depth
            num += a * b
            den += a * a
    if np.any(den < 1e-18):
        raise ValueError("the probe's ray is parallel to both cameras' view: s is not observable")
    return tip + (num / den)[:, None] * axis
