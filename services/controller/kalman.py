"""Beam position between camera frames: geometry at the pose rate plus a Kalman-filtered bias.

The 1 kHz ASAP pose, the calibrated tool offset and the plane predict the beam spot (servo.beam_from_pose)
without delay, but with a slowly varying error from the residual offset/plane calibration. Vision measures
the spot without that error but only at 30 Hz, noisily and late. So the filter's state is the in-plane
bias (vision minus geometry), a random walk (optionally with a velocity); the estimate at any tick is
geometry(pose at that tick) + bias. A vision result carries its frame's stamp: the bias is corrected
against the geometric prediction at that stamp, looked up in a short history of predictions, so the
frame's latency does not turn hand motion into a false bias.

The filter runs in frame-stamp time: it predicts from one frame's stamp to the next and updates; between
frames the bias is held (or extrapolated by its velocity).
"""
from __future__ import annotations

import bisect
from collections import deque

import numpy as np
from filterpy.kalman import KalmanFilter

from .servo import project_onto_plane, unit


class _EstimateState:
    """What both beam estimators answer alike: the plane's normal, the last vision update, the estimate."""

    _normal: np.ndarray | None
    _last_update_ns: int | None
    _estimate: np.ndarray | None

    def set_normal(self, normal) -> None:
        self._normal = None if normal is None else unit(normal)

    @property
    def last_update_stamp_ns(self) -> int | None:
        """Frame stamp of the last accepted vision measurement."""
        return self._last_update_ns

    @property
    def estimate_mm(self) -> np.ndarray | None:
        """Beam estimate at the latest predict() stamp (None before any pose)."""
        return None if self._estimate is None else self._estimate.copy()

    @property
    def calibrated(self) -> bool:
        """True once at least one vision measurement has been taken in."""
        return self._last_update_ns is not None


class BeamEstimator(_EstimateState):
    """Bias Kalman filter over the geometric beam prediction.

    q_mm2_per_s: random-walk spectral density of the bias (mm²/s).
    r_mm2: variance of one vision measurement per axis (mm²).
    p0_mm2: initial bias variance; large so the first frames are believed whatever the calibration.
    velocity: add a bias velocity (constant-velocity model, acceleration density q_vel_mm2_per_s3).
    normal: plane normal; residuals are projected onto the plane, so the bias stays in-plane.
    history_s: how far back geometric predictions are kept for late frames.
    gate_chi2: Mahalanobis gate on the innovation (None disables); after gate_resets_after rejections in a
        row the filter is re-initialised from the next measurement, so a real jump (new calibration, bumped
        tool) is re-learnt instead of being rejected forever.
    """

    def __init__(
        self,
        q_mm2_per_s: float = 1e-4,
        r_mm2: float = 1e-4,
        *,
        p0_mm2: float = 1.0,
        velocity: bool = False,
        q_vel_mm2_per_s3: float = 1e-3,
        normal=None,
        history_s: float = 0.5,
        gate_chi2: float | None = 16.0,
        gate_resets_after: int = 3,
        max_extrapolation_ns: int = 5_000_000,
    ):
        if q_mm2_per_s < 0 or r_mm2 <= 0 or p0_mm2 <= 0:
            raise ValueError("q must be >= 0, r and p0 > 0")
        self.q_mm2_per_s = float(q_mm2_per_s)
        self.r_mm2 = float(r_mm2)
        self.p0_mm2 = float(p0_mm2)
        self.velocity = bool(velocity)
        self.q_vel_mm2_per_s3 = float(q_vel_mm2_per_s3)
        self.history_ns = int(history_s * 1e9)
        self.gate_chi2 = gate_chi2
        self.gate_resets_after = int(gate_resets_after)
        self.max_extrapolation_ns = int(max_extrapolation_ns)
        self._normal = None if normal is None else unit(normal)
        # a frame shows the beam this long before its stamp (the calibration's image lag): its
        # measurement is compared with the geometry of that moment
        self.image_lag_ns = 0
        self._stamps: deque[int] = deque()
        self._geo: deque[np.ndarray] = deque()
        self.n_updates = 0
        self.n_rejected = 0
        self.reset()

    # --- configuration -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the bias (new calibration or plane); the pose history is kept."""
        dim = 6 if self.velocity else 3
        kf = KalmanFilter(dim_x=dim, dim_z=3)
        kf.x = np.zeros((dim, 1))
        kf.P = np.eye(dim) * self.p0_mm2
        if self.velocity:
            # A velocity prior of ~1 mm/s: bias drifts come from pivoting the tool, not from jumps.
            kf.P[3:, 3:] = np.eye(3) * 1.0
        kf.H = np.hstack([np.eye(3), np.zeros((3, dim - 3))])
        kf.R = np.eye(3) * self.r_mm2
        self._kf = kf
        self._last_update_ns: int | None = None
        self._consecutive_rejects = 0
        self._estimate: np.ndarray | None = None
        self._estimate_stamp_ns: int | None = None

    # --- state ---------------------------------------------------------------------------------
    def bias_mm(self, stamp_ns: int | None = None) -> np.ndarray:
        """The in-plane bias (vision - geometry) at stamp_ns (velocity-extrapolated if modelled)."""
        x = self._kf.x[:, 0]
        b = x[:3].copy()
        if self.velocity and stamp_ns is not None and self._last_update_ns is not None:
            b = b + x[3:] * ((stamp_ns - self._last_update_ns) * 1e-9)
        if self._normal is not None:
            b = project_onto_plane(b, self._normal)
        return b

    def bias_sigma_mm(self) -> float:
        """RMS standard deviation of the in-plane bias estimate."""
        P = self._kf.P[:3, :3]
        if self._normal is not None:
            Pn = np.eye(3) - np.outer(self._normal, self._normal)
            P = Pn @ P @ Pn
        return float(np.sqrt(max(np.trace(P), 0.0)))

    # --- history -------------------------------------------------------------------------------
    def geometric_at(self, stamp_ns: int) -> np.ndarray | None:
        """Geometric prediction at stamp_ns, linearly interpolated in the history; None if not covered."""
        if not self._stamps:
            return None
        if stamp_ns < self._stamps[0]:
            return None
        if stamp_ns >= self._stamps[-1]:
            if stamp_ns - self._stamps[-1] <= self.max_extrapolation_ns:
                return self._geo[-1].copy()
            return None
        i = bisect.bisect_right(self._stamps, stamp_ns)
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        g0, g1 = self._geo[i - 1], self._geo[i]
        if t1 == t0:
            return g1.copy()
        w = (stamp_ns - t0) / (t1 - t0)
        return (1.0 - w) * g0 + w * g1

    # --- events --------------------------------------------------------------------------------
    def predict(self, stamp_ns: int, geometric_beam_mm) -> np.ndarray | None:
        """Record the geometric prediction for this pose tick and return geometry + bias."""
        stamp_ns = int(stamp_ns)
        if geometric_beam_mm is None:
            self._estimate = None
            self._estimate_stamp_ns = stamp_ns
            return None
        g = np.asarray(geometric_beam_mm, dtype=float).reshape(3)
        # Poses come in stamp order; a repeated or older stamp only refreshes the estimate.
        if not self._stamps or stamp_ns > self._stamps[-1]:
            self._stamps.append(stamp_ns)
            self._geo.append(g)
            while self._stamps and self._stamps[0] < stamp_ns - self.history_ns:
                self._stamps.popleft()
                self._geo.popleft()
        self._estimate = g + self.bias_mm(stamp_ns)
        self._estimate_stamp_ns = stamp_ns
        return self._estimate.copy()

    def _transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        q = self.q_mm2_per_s
        if not self.velocity:
            return np.eye(3), np.eye(3) * q * dt_s
        F = np.eye(6)
        F[:3, 3:] = np.eye(3) * dt_s
        qa = self.q_vel_mm2_per_s3
        block = np.array([[dt_s**3 / 3.0 * qa + q * dt_s, dt_s**2 / 2.0 * qa], [dt_s**2 / 2.0 * qa, dt_s * qa]])
        return F, np.kron(block, np.eye(3))

    def update(self, frame_stamp_ns: int, measured_beam_mm) -> bool:
        """Correct the bias with a vision measurement taken at frame_stamp_ns. Returns True if used.

        Rejected: frames older than the last one used, frames outside the pose history, and innovations
        outside the gate (until gate_resets_after in a row, which re-initialise the filter).
        """
        frame_stamp_ns = int(frame_stamp_ns)
        if self._last_update_ns is not None and frame_stamp_ns <= self._last_update_ns:
            self.n_rejected += 1
            return False
        geo = self.geometric_at(frame_stamp_ns - self.image_lag_ns)
        if geo is None:
            self.n_rejected += 1
            return False
        z = np.asarray(measured_beam_mm, dtype=float).reshape(3) - geo
        if self._normal is not None:
            z = project_onto_plane(z, self._normal)
        kf = self._kf
        x_before, P_before = kf.x.copy(), kf.P.copy()
        if self._last_update_ns is not None:
            F, Q = self._transition((frame_stamp_ns - self._last_update_ns) * 1e-9)
            kf.predict(F=F, Q=Q)
        if self.gate_chi2 is not None and self._last_update_ns is not None:
            y = z - (kf.H @ kf.x)[:, 0]
            S = kf.H @ kf.P @ kf.H.T + kf.R
            d2 = float(y @ np.linalg.solve(S, y))
            if d2 > self.gate_chi2:
                self._consecutive_rejects += 1
                self.n_rejected += 1
                if self._consecutive_rejects >= self.gate_resets_after:
                    # Persistent disagreement is a real change: start again from this measurement.
                    self.reset()
                    self._kf.update(z.reshape(3, 1))
                    self._last_update_ns = frame_stamp_ns
                    self.n_updates += 1
                    self._refresh_estimate()
                    return True
                # Undo the predict: the stamp does not advance, so the next frame's predict covers the
                # whole gap once.
                kf.x, kf.P = x_before, P_before
                return False
        self._consecutive_rejects = 0
        kf.update(z.reshape(3, 1))
        self._last_update_ns = frame_stamp_ns
        self.n_updates += 1
        self._refresh_estimate()
        return True

    def _refresh_estimate(self) -> None:
        """Re-apply the new bias to the latest geometric prediction, so estimate_mm is current."""
        if self._geo and self._estimate_stamp_ns is not None and self._estimate is not None:
            self._estimate = self._geo[-1] + self.bias_mm(self._estimate_stamp_ns)


class VisionBeamFilter(_EstimateState):
    """The paper's estimate (II.D, last paragraph): the beam spot from vision alone, a constant-velocity
    Kalman filter corrected by each frame at its stamp and extrapolated to every pose tick in between.
    No geometry enters it (the ASAP pose, the offset and the plane predict nothing here); the same
    interface as BeamEstimator, so the controller runs with either (config "beam_estimate").

    q_acc_mm2_per_s3: white-acceleration density of the spot's motion (assumption); r_mm2: one vision
    measurement's variance per axis; normal: the plane's, the spot's motion is kept in it.
    """

    def __init__(self, q_acc_mm2_per_s3: float = 1.0, r_mm2: float = 1e-4, *, normal=None,
                 v0_mm2_per_s2: float = 1.0, max_extrapolation_s: float = 0.1):
        if q_acc_mm2_per_s3 < 0 or r_mm2 <= 0 or v0_mm2_per_s2 <= 0:
            raise ValueError("q must be >= 0, r and v0 > 0")
        self.q = float(q_acc_mm2_per_s3)
        self.r_mm2 = float(r_mm2)
        self.v0_mm2_per_s2 = float(v0_mm2_per_s2)
        self.max_extrapolation_ns = int(max_extrapolation_s * 1e9)
        self._normal = None if normal is None else unit(normal)
        self.image_lag_ns = 0        # kept for the interface: the paper's filter knows no image lag
        self.n_updates = 0
        self.n_rejected = 0
        self._geo: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None    # (6,) position mm, velocity mm/s
        self._P = np.eye(6)
        self._last_update_ns: int | None = None
        self._estimate: np.ndarray | None = None

    def restart(self, frame_stamp_ns: int, measured_beam_mm) -> None:
        """Forget the motion so far and start from this frame (a spot at rest there)."""
        self.reset()
        self.update(frame_stamp_ns, measured_beam_mm)

    def _in_plane(self, v: np.ndarray) -> np.ndarray:
        return v if self._normal is None else project_onto_plane(v, self._normal)

    def position_at(self, stamp_ns: int) -> np.ndarray | None:
        """The filtered spot extrapolated to stamp_ns (no further than max_extrapolation_s)."""
        if self._x is None:
            return None
        dt_ns = min(max(int(stamp_ns) - self._last_update_ns, 0), self.max_extrapolation_ns)
        return self._x[:3] + self._in_plane(self._x[3:]) * (dt_ns * 1e-9)

    def bias_mm(self, stamp_ns: int | None = None) -> np.ndarray:
        """Diagnostic only: how far the vision estimate is from the geometric prediction of the last tick."""
        if self._estimate is None or self._geo is None:
            return np.zeros(3)
        return self._in_plane(self._estimate - self._geo)

    def bias_sigma_mm(self) -> float:
        return float(np.sqrt(max(np.trace(self._P[:3, :3]), 0.0)))

    def predict(self, stamp_ns: int, geometric_beam_mm=None) -> np.ndarray | None:
        """The estimate at this pose tick; the geometric prediction is kept for the diagnostic only."""
        self._geo = None if geometric_beam_mm is None else np.asarray(geometric_beam_mm, dtype=float).reshape(3)
        self._estimate = self.position_at(stamp_ns)
        return self.estimate_mm

    def update(self, frame_stamp_ns: int, measured_beam_mm) -> bool:
        frame_stamp_ns = int(frame_stamp_ns)
        if self._last_update_ns is not None and frame_stamp_ns <= self._last_update_ns:
            self.n_rejected += 1
            return False
        z = np.asarray(measured_beam_mm, dtype=float).reshape(3)
        if self._x is None:
            self._x = np.concatenate([z, np.zeros(3)])
            self._P = np.diag([self.r_mm2] * 3 + [self.v0_mm2_per_s2] * 3)
        else:
            dt = (frame_stamp_ns - self._last_update_ns) * 1e-9
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt
            Q = np.kron(np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]) * self.q, np.eye(3))
            x, P = F @ self._x, F @ self._P @ F.T + Q
            H = np.hstack([np.eye(3), np.zeros((3, 3))])
            S = H @ P @ H.T + np.eye(3) * self.r_mm2
            K = P @ H.T @ np.linalg.inv(S)
            self._x = x + K @ (z - H @ x)
            self._P = (np.eye(6) - K @ H) @ P
        self._last_update_ns = frame_stamp_ns
        self.n_updates += 1
        return True
