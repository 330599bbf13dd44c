"""Scoring from the post-operative photograph, as the paper's lab scored: registered to the plan from
what the image shows, not handed over registered.

The photograph is the left camera's view of the surface after the treatment, probe withdrawn. The plan's
targets are where the software put them, in its own ASAP frame; the photograph is mapped onto the
software's own reconstructed plane through its own left projection matrix (a plane-to-image homography
H = M_left [u v p0]), rectified top-down, and then scored like the scanned slide: burns found by ellipse
fit / k-means (services/scoring/image.py), matched to the targets. A shift that the cameras and the plane
share with the targets (the software's frame against the world's) is therefore not counted, exactly as
when targets are overlaid on a microscope photograph; lens distortion, which the software does not
model, is.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from services.scoring import image as img_score

RECTIFIED_MM_PER_PX = 0.005     # the rectified photograph's scale (the camera's own is ~10 um/px)
MARGIN_MM = 0.6                 # around the targets' extent: a burn's radius and its error, with room


def plane_to_image(M_left: np.ndarray, point_mm: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray) -> np.ndarray:
    """3x3 homography from plane (u, v) mm (about `point_mm` along the two axes) to left-image pixels."""
    M = np.asarray(M_left, float)
    return np.column_stack([M[:, :3] @ axis_u, M[:, :3] @ axis_v, M @ np.append(point_mm, 1.0)])


def _targets_uv(targets_mm, p0: np.ndarray, U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The targets' (u, v) mm on the software's plane, about `p0`."""
    return (np.asarray(targets_mm, float).reshape(-1, 3) - p0) @ np.column_stack([U, V])


def score_photo(photo_bgr: np.ndarray, M_left: np.ndarray, point_mm: np.ndarray, axis_u: np.ndarray,
                axis_v: np.ndarray, targets_mm: np.ndarray, annotate_path: str | Path | None = None,
                mm_per_px: float = RECTIFIED_MM_PER_PX) -> img_score.ImageScore:
    """Rectify the photograph onto the software's plane and score it against the targets (ASAP mm)."""
    p0, U, V = (np.asarray(a, float) for a in (point_mm, axis_u, axis_v))
    t_uv = _targets_uv(targets_mm, p0, U, V)
    lo, hi = t_uv.min(axis=0) - MARGIN_MM, t_uv.max(axis=0) + MARGIN_MM
    w_px, h_px = (int(math.ceil((hi[i] - lo[i]) / mm_per_px)) + 1 for i in (0, 1))
    # rectified pixel (c, r) is at plane (lo_u + c s, hi_v - r s): v up, as the scanned slide
    S = np.array([[mm_per_px, 0.0, lo[0]], [0.0, -mm_per_px, hi[1]], [0.0, 0.0, 1.0]])
    A = plane_to_image(M_left, p0, U, V) @ S
    rect = cv2.warpPerspective(photo_bgr, A, (w_px, h_px), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)
    centre = t_uv.mean(axis=0)
    mapping = img_score.PixelMapping(mm_per_px=mm_per_px,
                                     origin_px=((centre[0] - lo[0]) / mm_per_px, (hi[1] - centre[1]) / mm_per_px),
                                     v_up=True)
    return img_score.score_image(rect, t_uv - centre, mapping, annotate_path=annotate_path)


def view_errors_um(burn_px: np.ndarray, M_left: np.ndarray, point_mm: np.ndarray, axis_u: np.ndarray,
                   axis_v: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
    """Each target's error as the photograph shows it, from where the burn's true centre is in it
    (`burn_px`, one row per target, NaN where none): the same mapping onto the software's plane as
    `score_photo`, without the burn detector. This is the paper's 2D target-to-burn distance with the
    targets overlaid through the software's own camera; a shift that the software's frame and its
    targets share is not in it (the truth error in ASAP mm counts it)."""
    p0, U, V = (np.asarray(a, float) for a in (point_mm, axis_u, axis_v))
    t_uv = _targets_uv(targets_mm, p0, U, V)
    px = np.asarray(burn_px, float).reshape(-1, 2)
    h = np.hstack([px, np.ones((len(px), 1))]) @ np.linalg.inv(plane_to_image(M_left, p0, U, V)).T
    uv = h[:, :2] / h[:, 2:3]
    return np.linalg.norm(uv - t_uv, axis=1) * 1e3
