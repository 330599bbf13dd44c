"""Planes in the ASAP frame: a RANSAC fit through points (the surface, paper II.C.1), and the
left-to-right homography a plane induces between the cameras (eq. 6)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Plane:
    """A plane in the ASAP frame; field names follow protocol.messages.Surface."""
    normal: np.ndarray        # (3,) unit, toward the microscope (+z side)
    point_mm: np.ndarray      # (3,) on the plane: the centroid of the inliers
    inlier_count: int
    rms_mm: float             # RMS orthogonal distance of the inliers
    inlier_mask: np.ndarray   # (N,) bool over the fitted points
    axis_u: np.ndarray        # (3,) in-plane unit axis: world +x projected onto the plane
    axis_v: np.ndarray        # (3,) normal x axis_u, so (u, v, normal) is right-handed

    @property
    def samples(self) -> int:
        return int(self.inlier_mask.size)

    def signed_distance_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Distance along the normal (positive on the microscope's side)."""
        return (np.asarray(points_mm, dtype=np.float64).reshape(-1, 3) - self.point_mm) @ self.normal

    def to_plane_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """In-plane coordinates (N, 2) of points projected orthogonally onto the plane."""
        d = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3) - self.point_mm
        return np.column_stack([d @ self.axis_u, d @ self.axis_v])

    def from_plane_mm(self, uv_mm: np.ndarray) -> np.ndarray:
        """ASAP points (N, 3) of in-plane coordinates (N, 2)."""
        uv = np.asarray(uv_mm, dtype=np.float64).reshape(-1, 2)
        return self.point_mm + uv[:, :1] * self.axis_u + uv[:, 1:2] * self.axis_v

    def intersect_ray_mm(self, origin_mm: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """Where origin + s * direction meets the plane (eq. 14); None when parallel."""
        o = np.asarray(origin_mm, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        den = float(d @ self.normal)
        if abs(den) < 1e-12:
            return None
        return o + ((self.point_mm - o) @ self.normal / den) * d

    def basis(self) -> np.ndarray:
        """4x3 matrix B with homogeneous ASAP point = B @ [u, v, 1]."""
        B = np.zeros((4, 3))
        B[:3, 0] = self.axis_u
        B[:3, 1] = self.axis_v
        B[:3, 2] = self.point_mm
        B[3, 2] = 1.0
        return B

    def to_dict(self) -> dict:
        return {"normal": self.normal.tolist(), "point_mm": self.point_mm.tolist(),
                "inlier_count": int(self.inlier_count), "rms_mm": float(self.rms_mm),
                "inlier_mask": self.inlier_mask.tolist(), "axis_u": self.axis_u.tolist(),
                "axis_v": self.axis_v.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Plane:
        return cls(normal=np.asarray(d["normal"], float), point_mm=np.asarray(d["point_mm"], float),
                   inlier_count=int(d["inlier_count"]), rms_mm=float(d["rms_mm"]),
                   inlier_mask=np.asarray(d["inlier_mask"], bool),
                   axis_u=np.asarray(d["axis_u"], float), axis_v=np.asarray(d["axis_v"], float))


def plane_from_normal_point(normal: np.ndarray, point_mm: np.ndarray,
                            inlier_mask: np.ndarray | None = None, rms_mm: float = 0.0) -> Plane:
    """A Plane with the conventions' orientation and in-plane axes."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n[2] < 0:
        n = -n  # toward the microscope
    # u: world +x projected onto the plane (world +y if the plane is nearly vertical to x).
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = ref - (ref @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    mask = np.ones(0, bool) if inlier_mask is None else np.asarray(inlier_mask, bool)
    return Plane(normal=n, point_mm=np.asarray(point_mm, dtype=np.float64), inlier_count=int(mask.sum()),
                 rms_mm=float(rms_mm), inlier_mask=mask, axis_u=u, axis_v=v)


def _least_squares_plane(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthogonal least squares: normal = eigenvector of the smallest eigenvalue of the scatter
    matrix of the centred points (a 3x3 problem, not an SVD of the tall point matrix)."""
    c = pts.mean(axis=0)
    d = pts - c
    _, evecs = np.linalg.eigh(d.T @ d)
    return evecs[:, 0], c


def fit_plane(points_mm: np.ndarray, threshold_mm: float = 0.15, seed: int = 0,
              iterations: int = 300, refine_rounds: int = 3) -> Plane:
    """RANSAC plane (3-point hypotheses, most inliers within threshold_mm), then least squares.

    OpenCV's Python build has no plane RANSAC, so the hypotheses are scored here, all at once with
    numpy. After the best hypothesis, the plane is refitted to its inliers and the inliers
    re-selected a few times, so the final mask and fit agree.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_mm must have shape (N, 3), got {pts.shape}")
    n = pts.shape[0]
    if n < 3:
        raise ValueError(f"a plane needs at least 3 points, got {n}")
    rng = np.random.default_rng(seed)
    idx = np.array([rng.choice(n, 3, replace=False) for _ in range(iterations)])
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12  # collinear triples define no plane
    if not np.any(ok):
        raise ValueError("all sampled point triples are collinear; the points do not span a plane")
    normals = normals[ok] / norms[ok, None]
    a = a[ok]
    dist = np.abs(normals @ pts.T - np.sum(normals * a, axis=1)[:, None])  # (K, N)
    inl = dist <= threshold_mm
    counts = inl.sum(axis=1)
    # Ties broken by the smaller inlier spread (MSAC-like), so noise-free data picks the exact plane.
    spread = np.where(inl, dist, 0.0).sum(axis=1)
    best = np.lexsort((spread, -counts))[0]
    mask = inl[best]
    normal, centre = normals[best], a[best]
    for _ in range(refine_rounds):
        if mask.sum() < 3:
            break
        normal, centre = _least_squares_plane(pts[mask])
        new = np.abs((pts - centre) @ normal) <= threshold_mm
        if np.array_equal(new, mask):
            break
        mask = new
    normal, centre = _least_squares_plane(pts[mask])
    rms = float(np.sqrt(np.mean(((pts[mask] - centre) @ normal) ** 2)))
    return plane_from_normal_point(normal, centre, mask, rms)


def msac_cost(plane: Plane, points_mm: np.ndarray, threshold_mm: float) -> float:
    """Mean truncated squared distance, min(d, threshold)^2, of points to the plane (mm^2): how well a
    plane explains a point set, outliers counted at the threshold (MSAC's score)."""
    d = np.abs(plane.signed_distance_mm(points_mm))
    return float(np.mean(np.minimum(d, threshold_mm) ** 2))


def plane_homography(M_left: np.ndarray, M_right: np.ndarray, plane: Plane) -> np.ndarray:
    """H (3, 3): right px ~ H @ left px for points on the plane (eq. 6).

    Closed form: a plane point is B @ [u, v, 1] (Plane.basis), so camera c sees it at A_c @ [u, v, 1]
    with A_c = M_c @ B, and H = A_R @ inv(A_L). Scaled so H[2, 2] = 1.
    """
    B = plane.basis()
    A_l = np.asarray(M_left, dtype=np.float64) @ B
    A_r = np.asarray(M_right, dtype=np.float64) @ B
    H = A_r @ np.linalg.inv(A_l)
    return H / H[2, 2]


def apply_homography(H: np.ndarray, pts_px: np.ndarray) -> np.ndarray:
    """Map pixels (N, 2) through H."""
    x = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
    H = np.asarray(H, dtype=np.float64)
    h = x @ H[:, :2].T + H[:, 2]
    return h[:, :2] / h[:, 2:3]


def pixels_to_plane_mm(M: np.ndarray, plane: Plane, pts_px: np.ndarray) -> np.ndarray:
    """ASAP points (N, 3) where the rays of pixels seen by camera M meet the plane."""
    B = plane.basis()
    uv1 = apply_homography(np.linalg.inv(np.asarray(M, dtype=np.float64) @ B), pts_px)
    return plane.from_plane_mm(uv1)
