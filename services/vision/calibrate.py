"""Joint tool-offset and camera calibration (paper eqs. 1-4).

The ASAP measures the moving platform, not the tip; the tip is `p + R @ offset` with
`offset = Rx(theta_x) @ Ry(theta_y) @ [0, 0, l0]` (docs/conventions.md). For a candidate
(theta_x, theta_y, l0) both projection matrices are re-estimated by DLT from the tip positions and the
tip detections, and the summed squared reprojection error in both images (eq. 4) is minimised with
Nelder-Mead (the paper's fminsearch).

Observability: a DLT absorbs any affine change of the 3D points, so an offset error is visible only
through the part of `R_i @ d_offset` that is not an affine function of the tip positions. A constant
orientation makes the offset a pure translation (invisible); tilts coupled to position (pivoting about
a fixed RCM) make it nearly affine (almost invisible). The data must vary the tool's orientation
about two axes independently of where the tip is. `offset_std_mm` (from the Gauss-Newton covariance
at the optimum) says how well this data set pinned the offset down.

Image lag: a frame may show the scene a few milliseconds before the ASAP pose filed with it (exposure
to trigger stamp, the tracker's own delay). On a scan moving the tip at several mm/s, 6 ms is tens of
micrometres along the motion, which the fit would otherwise spend on the offset (0.27 mm of offset
error measured on such a scan). Given each pose's velocity, the lag is a fourth parameter of the same
fit: the tip a frame shows is that of the pose `lag_s` earlier, `p - lag v + (R - lag [w]x R) offset`.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from protocol.rig import NOMINAL_L0_MM as L0_NOMINAL_MM
from services.geometry.camera import dlt_projection, project


def rot_x(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def tool_offset_mm(theta_x_rad: float, theta_y_rad: float, l0_mm: float) -> np.ndarray:
    """Eq. 3: the tip offset in the platform frame."""
    return rot_x(theta_x_rad) @ rot_y(theta_y_rad) @ np.array([0.0, 0.0, l0_mm])


def offset_to_angles(offset_mm: np.ndarray) -> tuple[float, float, float]:
    """Inverse of tool_offset_mm: (theta_x_rad, theta_y_rad, l0_mm)."""
    x, y, z = np.asarray(offset_mm, dtype=np.float64)
    l0 = float(np.sqrt(x * x + y * y + z * z))
    theta_y = float(np.arcsin(x / l0))
    theta_x = float(np.arctan2(-y, z))
    return theta_x, theta_y, l0


def skew(w: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices of (N, 3) vectors."""
    w = np.asarray(w, dtype=np.float64).reshape(-1, 3)
    S = np.zeros((len(w), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return S


def shift_poses(p_mm: np.ndarray, R: np.ndarray, v_mm_s: np.ndarray, w_rad_s: np.ndarray,
                lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The poses `lag_s` earlier, from their linear (mm/s) and angular (rad/s, ASAP frame) velocities."""
    p = np.asarray(p_mm, dtype=np.float64).reshape(-1, 3)
    Rs = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    if lag_s == 0.0:
        return p, Rs
    dR = Rotation.from_rotvec(-float(lag_s) * np.asarray(w_rad_s, dtype=np.float64).reshape(-1, 3)).as_matrix()
    return p - float(lag_s) * np.asarray(v_mm_s, dtype=np.float64).reshape(-1, 3), dR @ Rs


def pose_velocities(stamps_ns, p_mm, R, max_gap_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(v_mm_s, w_rad_s), each (N, 3): central differences of a sequence of poses (sorted by stamp),
    one-sided at the ends and across gaps over max_gap_s; zero for a pose with no neighbour."""
    t = np.asarray(stamps_ns, dtype=np.float64) * 1e-9
    p = np.asarray(p_mm, dtype=np.float64).reshape(-1, 3)
    Rs = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    n = len(t)
    v, w = np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        lo = i - 1 if i > 0 and t[i] - t[i - 1] <= max_gap_s else i
        hi = i + 1 if i + 1 < n and t[i + 1] - t[i] <= max_gap_s else i
        if hi == lo:
            continue
        dt = t[hi] - t[lo]
        v[i] = (p[hi] - p[lo]) / dt
        w[i] = Rotation.from_matrix(Rs[hi] @ Rs[lo].T).as_rotvec() / dt
    return v, w


def tip_positions_mm(p_mm: np.ndarray, R: np.ndarray, offset_mm: np.ndarray) -> np.ndarray:
    """Eq. 2 for N poses: tip = p + R @ offset, shape (N, 3)."""
    return np.asarray(p_mm, dtype=np.float64) + np.einsum("nij,j->ni", np.asarray(R, dtype=np.float64),
                                                         np.asarray(offset_mm, dtype=np.float64))


@dataclass
class CalibrationResult:
    """What the calibration found; field names follow protocol.messages.Calibration."""
    M_left: np.ndarray                 # (3, 4) px from homogeneous ASAP mm
    M_right: np.ndarray                # (3, 4)
    tip_offset_mm: np.ndarray          # (3,) in the platform frame
    theta_x_rad: float
    theta_y_rad: float
    l0_mm: float
    l0_nominal_mm: float
    reprojection_before_px: float      # mean over both images, nominal offset [0, 0, l0_nominal]
    reprojection_after_px: float       # mean over both images, optimised offset
    reprojection_after_left_px: float
    reprojection_after_right_px: float
    samples: int                       # correspondences given
    inliers: int                       # correspondences kept by the outlier gate
    inlier_mask: np.ndarray            # (samples,) bool
    offset_std_mm: np.ndarray          # (3,) 1-sigma of tip_offset_mm from the data; large = unobservable
    converged: bool
    iterations: int
    objective_px2: float               # eq. 4 on the inliers at the optimum
    notes: list[str] = field(default_factory=list)
    image_lag_s: float = 0.0           # how much older a frame's content is than its pose (fitted, or 0)
    algorithm: str = "micron"          # the pipeline that made it (VisionHistory.calibrate): micron or paper

    def tip_mm(self, p_mm: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Tip position(s) for platform pose(s) with the calibrated offset."""
        p = np.asarray(p_mm, dtype=np.float64)
        R = np.asarray(R, dtype=np.float64)
        if p.ndim == 1:
            return p + R @ self.tip_offset_mm
        return tip_positions_mm(p, R, self.tip_offset_mm)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, np.ndarray):
                d[k] = v.tolist()
            elif isinstance(v, (np.floating, np.integer, np.bool_)):
                d[k] = v.item()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CalibrationResult:
        kw = dict(d)
        for k in ("M_left", "M_right", "tip_offset_mm", "offset_std_mm"):
            kw[k] = np.asarray(kw[k], dtype=np.float64)
        kw["inlier_mask"] = np.asarray(kw["inlier_mask"], dtype=bool)
        kw["notes"] = list(kw.get("notes", []))
        for k in ("M_left", "M_right"):
            if kw[k].shape != (3, 4):
                raise ValueError(f"calibration field {k} must be 3x4, got {kw[k].shape}")
        return cls(**kw)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> CalibrationResult:
        return cls.from_dict(json.loads(Path(path).read_text()))


LAG_SCALE = 30.0   # the lag parameter is lag_s * LAG_SCALE: the simplex's 0.3 step is 10 ms


class _Problem:
    """Eq. 4 for a parameter vector q = (theta_x * l0n, theta_y * l0n, l0), all millimetres at the
    tip (the angles scaled by the nominal length, so one simplex size suits all three), and with
    velocities given a fourth, the image lag (lag_s * LAG_SCALE)."""

    def __init__(self, p, Rs, xl, xr, l0_nominal_mm, v=None, w=None):
        self.p, self.Rs, self.xl, self.xr = p, Rs, xl, xr
        self.v, self.w = v, w
        self.scale = l0_nominal_mm
        # d(tip)/d(lag) = -(v + [w]x R offset): precomputed parts
        self.wR = None if w is None else skew(w) @ Rs

    @property
    def fits_lag(self) -> bool:
        return self.v is not None

    def subset(self, mask):
        return _Problem(self.p[mask], self.Rs[mask], self.xl[mask], self.xr[mask], self.scale,
                        None if self.v is None else self.v[mask], None if self.w is None else self.w[mask])

    def offset(self, q):
        return tool_offset_mm(q[0] / self.scale, q[1] / self.scale, q[2])

    def lag_s(self, q) -> float:
        return float(q[3]) / LAG_SCALE if self.fits_lag and len(q) > 3 else 0.0

    def tips(self, q):
        off = self.offset(q)
        tips = tip_positions_mm(self.p, self.Rs, off)
        lag = self.lag_s(q)
        if lag:
            tips = tips - lag * (self.v + np.einsum("nij,j->ni", self.wR, off))
        return tips

    def residuals(self, q):
        """Residual vector (4N,) with both cameras re-fitted by DLT, and the cameras."""
        tips = self.tips(q)
        xl, xr = self.xl, self.xr
        M_l, M_r = dlt_projection(tips, xl), dlt_projection(tips, xr)
        return np.concatenate([(project(M_l, tips) - xl).ravel(), (project(M_r, tips) - xr).ravel()]), M_l, M_r

    def point_errors(self, q, M_l=None, M_r=None):
        """Per-point reprojection error in each image (cameras re-fitted unless given)."""
        tips = self.tips(q)
        xl, xr = self.xl, self.xr
        if M_l is None:
            M_l, M_r = dlt_projection(tips, xl), dlt_projection(tips, xr)
        return (np.linalg.norm(project(M_l, tips) - xl, axis=1),
                np.linalg.norm(project(M_r, tips) - xr, axis=1), M_l, M_r)


def median_gate(errors_px: np.ndarray, k: float, floor_px: float) -> np.ndarray:
    """Inliers: errors at most k times the median (a Rayleigh median is 1.18 sigma), or the floor."""
    thr = max(k * float(np.median(errors_px)), floor_px)
    return errors_px <= thr


def calibrate(p_mm: np.ndarray, R: np.ndarray, tip_left_px: np.ndarray, tip_right_px: np.ndarray,
              l0_nominal_mm: float = L0_NOMINAL_MM, robust: bool = True,
              gate_k: float = 4.0, gate_floor_px: float = 1.0, max_rounds: int = 4,
              max_evaluations: int = 8000, v_mm_s: np.ndarray | None = None,
              w_rad_s: np.ndarray | None = None) -> CalibrationResult:
    """Joint calibration from N platform poses and the tip detected in both images.

    p_mm (N, 3), R (N, 3, 3) from ASAP; tip_left_px, tip_right_px (N, 2). With `robust`, gross
    detection failures are dropped by a median-based gate on the per-point reprojection error
    (repeated after the optimisation, since the nominal offset inflates the first residuals).
    With the poses' velocities (v_mm_s (N, 3), w_rad_s (N, 3) in the ASAP frame) the image lag is
    fitted too (module docstring); without them it is taken as zero.
    """
    p = np.asarray(p_mm, dtype=np.float64)
    Rs = np.asarray(R, dtype=np.float64)
    xl = np.asarray(tip_left_px, dtype=np.float64)
    xr = np.asarray(tip_right_px, dtype=np.float64)
    n = p.shape[0]
    if p.shape != (n, 3) or Rs.shape != (n, 3, 3) or xl.shape != (n, 2) or xr.shape != (n, 2):
        raise ValueError(f"shapes must be p (N,3), R (N,3,3), left/right (N,2); got "
                         f"{p.shape} {Rs.shape} {xl.shape} {xr.shape}")
    if n < 12:
        raise ValueError(f"calibration needs at least 12 poses, got {n}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(Rs)) and np.all(np.isfinite(xl))
            and np.all(np.isfinite(xr))):
        raise ValueError("calibration inputs contain NaN or inf: pass only valid detections")
    fit_lag = v_mm_s is not None and w_rad_s is not None
    if fit_lag:
        v_mm_s = np.asarray(v_mm_s, dtype=np.float64)
        w_rad_s = np.asarray(w_rad_s, dtype=np.float64)
        if v_mm_s.shape != (n, 3) or w_rad_s.shape != (n, 3) or not (np.all(np.isfinite(v_mm_s))
                                                                    and np.all(np.isfinite(w_rad_s))):
            raise ValueError(f"velocities must be finite (N, 3) arrays, got {v_mm_s.shape} {w_rad_s.shape}")
    full = _Problem(p, Rs, xl, xr, l0_nominal_mm, v_mm_s if fit_lag else None, w_rad_s if fit_lag else None)
    notes: list[str] = []
    q = np.array([0.0, 0.0, l0_nominal_mm] + ([0.0] if fit_lag else []))

    def gate(prob, qq, M_l=None, M_r=None):
        el, er, _, _ = prob.point_errors(qq, M_l, M_r)
        return median_gate(el, gate_k, gate_floor_px) & median_gate(er, gate_k, gate_floor_px)

    mask = np.ones(n, dtype=bool)
    if robust:
        # Iterate DLT and gate with the nominal offset: a gross outlier would otherwise drag M.
        for _ in range(max_rounds):
            _, _, M_l, M_r = full.subset(mask).point_errors(q)
            new = gate(full, q, M_l, M_r)
            if np.array_equal(new, mask):
                break
            mask = new
    el, er, _, _ = full.subset(mask).point_errors(q)
    before_px = float(np.mean(np.concatenate([el, er])))

    res = None
    for _ in range(max_rounds if robust else 1):
        prob = full.subset(mask)

        def objective(qq: np.ndarray) -> float:
            r, _, _ = prob.residuals(qq)
            return float(r @ r)

        # Steps of 0.3 mm at the tip: tens of pixels, well above the noise.
        simplex = np.vstack([q] + [q + 0.3 * e for e in np.eye(q.size)])
        res = minimize(objective, q, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-6, "fatol": 1e-9,
                                "maxiter": max_evaluations, "maxfev": max_evaluations})
        q = res.x
        if not robust:
            break
        _, _, M_l, M_r = prob.point_errors(q)
        new = gate(full, q, M_l, M_r)
        if np.array_equal(new, mask):
            break
        mask = new

    prob = full.subset(mask)
    offset = prob.offset(q)
    r, M_l, M_r = prob.residuals(q)
    el, er, _, _ = prob.point_errors(q, M_l, M_r)
    std = _offset_std(prob, q, r)
    if not np.all(np.isfinite(std)) or np.max(std) > 0.05:
        notes.append("tool offset poorly determined by this data (std > 50 um): vary the tool's "
                     "orientation about two axes, independently of the tip position")
    if n - mask.sum() > 0:
        notes.append(f"{n - int(mask.sum())} of {n} correspondences rejected as outliers")
    theta_x, theta_y, l0 = offset_to_angles(offset)
    return CalibrationResult(
        M_left=M_l, M_right=M_r, tip_offset_mm=offset, theta_x_rad=theta_x, theta_y_rad=theta_y,
        l0_mm=l0, l0_nominal_mm=float(l0_nominal_mm), reprojection_before_px=before_px,
        reprojection_after_px=float(np.mean(np.concatenate([el, er]))),
        reprojection_after_left_px=float(np.mean(el)), reprojection_after_right_px=float(np.mean(er)),
        samples=n, inliers=int(mask.sum()), inlier_mask=mask, offset_std_mm=std,
        converged=bool(res.success), iterations=int(res.nit), objective_px2=float(r @ r), notes=notes,
        image_lag_s=prob.lag_s(q))


def _offset_std(prob: _Problem, q: np.ndarray, r0: np.ndarray, step: float = 1e-3) -> np.ndarray:
    """1-sigma of the offset from the Gauss-Newton covariance s^2 (J^T J)^-1 of eq. 4's residuals."""
    J = np.zeros((r0.size, q.size))
    for k in range(q.size):
        dq = np.zeros(q.size)
        dq[k] = step
        J[:, k] = (prob.residuals(q + dq)[0] - prob.residuals(q - dq)[0]) / (2 * step)
    # Each camera's DLT spends 11 degrees of freedom; the parameters the rest.
    dof = max(r0.size - 22 - q.size, 1)
    s2 = float(r0 @ r0) / dof
    try:
        cov_q = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(3, np.inf)
    # Propagate from the optimiser's offset parameters to the offset's Cartesian components.
    A = np.zeros((3, 3))
    for k in range(3):
        dq = np.zeros(q.size)
        dq[k] = step
        A[:, k] = (prob.offset(q + dq) - prob.offset(q - dq)) / (2 * step)
    cov = A @ cov_q[:3, :3] @ A.T
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))
