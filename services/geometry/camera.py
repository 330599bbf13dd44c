"""Projective geometry of the stereo microscope: DLT (eq. 1), projection, triangulation (eq. 5).

A camera is a 3x4 matrix M with [u v 1]^T ~ M @ [X Y Z 1]^T, X in ASAP millimetres, (u, v) in OpenCV
pixels (docs/conventions.md).
"""
from __future__ import annotations

import cv2
import numpy as np


def _as_points(points: np.ndarray, dim: int, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} contains NaN or inf")
    return pts


def _normalising_transform(pts: np.ndarray) -> np.ndarray:
    """Hartley's isotropic scaling: centroid to the origin, mean distance sqrt(dim)."""
    dim = pts.shape[1]
    centroid = pts.mean(axis=0)
    mean_dist = np.mean(np.linalg.norm(pts - centroid, axis=1))
    if mean_dist <= 0.0:
        raise ValueError("points are all identical; DLT needs spread-out correspondences")
    s = np.sqrt(dim) / mean_dist
    T = np.eye(dim + 1)
    T[:dim, :dim] *= s
    T[:dim, dim] = -s * centroid
    return T


def dlt_projection(points_3d_mm: np.ndarray, points_2d_px: np.ndarray) -> np.ndarray:
    """Normalised DLT: the 3x4 projection matrix M best explaining points_2d ~ M @ points_3d
    (Hartley normalisation, then the null vector of the stacked constraints in the least-squares
    sense).

    Needs N >= 6 correspondences, not all on one plane. M is scaled so that its third row's first
    three entries have unit norm and points in front of the camera have positive depth.
    """
    X = _as_points(points_3d_mm, 3, "points_3d_mm")
    x = _as_points(points_2d_px, 2, "points_2d_px")
    n = X.shape[0]
    if x.shape[0] != n:
        raise ValueError(f"{n} 3D points but {x.shape[0]} 2D points")
    if n < 6:
        raise ValueError(f"DLT needs at least 6 correspondences, got {n}")
    T3 = _normalising_transform(X)
    T2 = _normalising_transform(x)
    Xn = X @ T3[:3, :3].T + T3[:3, 3]
    xn = x @ T2[:2, :2].T + T2[:2, 2]
    Xh = np.hstack([Xn, np.ones((n, 1))])
    A = np.zeros((2 * n, 12))
    # Rows of the cross-product constraint x × (M X) = 0 (two independent ones per point).
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -xn[:, 0:1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -xn[:, 1:2] * Xh
    # The right singular vector of the smallest singular value of A is the eigenvector of the
    # smallest eigenvalue of the 12x12 A^T A. After Hartley's normalisation its conditioning is
    # ample, and a 12x12 eigenproblem avoids LAPACK's threaded SVD of a tall matrix, which on a
    # busy 2-core machine costs 100x more (calibration runs thousands of DLTs).
    _, evecs = np.linalg.eigh(A.T @ A)
    Mn = evecs[:, 0].reshape(3, 4)
    M = np.linalg.inv(T2) @ Mn @ T3
    return _canonical_scale(M, X)


def _canonical_scale(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Fix M's arbitrary scale and sign, so matrices compare and depths are positive."""
    M = M / np.linalg.norm(M[2, :3])
    depth = X @ M[2, :3] + M[2, 3]
    if np.median(depth) < 0:
        M = -M
    return M


def project(M: np.ndarray, points_3d_mm: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of ASAP points (N, 3) through the camera M (3, 4)."""
    X = np.asarray(points_3d_mm, dtype=np.float64).reshape(-1, 3)
    h = X @ M[:, :3].T + M[:, 3]
    return h[:, :2] / h[:, 2:3]


def triangulate(M_left: np.ndarray, M_right: np.ndarray,
                pts_left_px: np.ndarray, pts_right_px: np.ndarray) -> np.ndarray:
    """ASAP points (N, 3) from matched pixels in the left and right images (eq. 5)."""
    xl = np.asarray(pts_left_px, dtype=np.float64).reshape(-1, 2)
    xr = np.asarray(pts_right_px, dtype=np.float64).reshape(-1, 2)
    if xl.shape != xr.shape:
        raise ValueError(f"left {xl.shape} and right {xr.shape} point arrays differ")
    Ml = np.asarray(M_left, dtype=np.float64)
    Mr = np.asarray(M_right, dtype=np.float64)
    # OpenCV solves the homogeneous linear system; it expects 2xN arrays.
    Xh = cv2.triangulatePoints(Ml, Mr, np.ascontiguousarray(xl.T), np.ascontiguousarray(xr.T))
    return (Xh[:3] / Xh[3]).T


def reprojection_errors(M: np.ndarray, points_3d_mm: np.ndarray, points_2d_px: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) in pixels between the projection of each 3D point and its detection."""
    return np.linalg.norm(project(M, points_3d_mm) - np.asarray(points_2d_px, dtype=np.float64), axis=1)


def camera_centre_mm(M: np.ndarray) -> np.ndarray:
    """The optical centre: the right null vector of M."""
    _, _, vt = np.linalg.svd(M)
    c = vt[-1]
    return c[:3] / c[3]


def look_at_camera(centre_mm: np.ndarray, target_mm: np.ndarray, focal_px: float,
                   width_px: int = 800, height_px: int = 600,
                   up: np.ndarray = (0.0, 1.0, 0.0)) -> np.ndarray:
    """A pinhole M at centre_mm looking at target_mm (for synthetic tests and the benchmark).

    Image +v (down) is chosen opposite to the world direction `up` projected on the image plane.
    """
    c = np.asarray(centre_mm, dtype=np.float64)
    z = np.asarray(target_mm, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    y = -(np.asarray(up, dtype=np.float64) - np.dot(up, z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    Rcw = np.vstack([x, y, z])
    K = np.array([[focal_px, 0.0, (width_px - 1) / 2.0],
                  [0.0, focal_px, (height_px - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    return K @ np.hstack([Rcw, (-Rcw @ c)[:, None]])
