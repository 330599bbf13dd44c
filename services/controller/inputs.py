"""What the controller knows of the rig now, from its inputs alone: the calibrated tool offset, the
reconstructed plane, the eye's transform from the tracker, the latest pose (tip, depth) and the latest
vision frame, with the beam estimate they feed (kalman.py). No program and no firing here: core.py
decides with what this holds."""
from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from .kalman import BeamEstimator, VisionBeamFilter
from .programs import vec3
from .servo import NoIntersection, Plane, beam_from_pose, intersect_probe_with_plane, project_onto_plane, tip_from_pose


def _is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return (T.shape == (4, 4) and np.all(np.isfinite(T)) and np.allclose(T[3], [0, 0, 0, 1], atol=1e-9)
            and np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0)


def make_estimator(cfg: dict):
    """The beam estimate the configuration names: "fused" (geometry + vision's bias) or "vision" alone."""
    if cfg["beam_estimate"] == "vision":
        return VisionBeamFilter(cfg["vision_kf_q_mm2_per_s3"], cfg["kalman_r_mm2"])
    if cfg["beam_estimate"] != "fused":
        raise ValueError(f"beam_estimate must be 'fused' or 'vision', not {cfg['beam_estimate']!r}")
    return BeamEstimator(
        cfg["kalman_q_mm2_per_s"], cfg["kalman_r_mm2"], p0_mm2=cfg["kalman_p0_mm2"],
        velocity=cfg["kalman_velocity"], history_s=cfg["pose_history_s"],
        gate_chi2=cfg["kalman_gate_chi2"], gate_resets_after=cfg["kalman_gate_resets_after"])


class Inputs:
    def __init__(self, cfg: dict):
        self.config = cfg
        self.offset = vec3("offset_mm", cfg["offset_mm"])
        self.estimator = make_estimator(cfg)
        self.plan_plane: Plane | None = None
        # tracker
        self.T = np.eye(4)
        self.tracker_healthy = False
        self.tracker_stamp_ns: int | None = None
        # latest inputs
        self.now: int | None = None
        self.tip: np.ndarray | None = None
        self.d_tip: float | None = None
        self.tips: deque = deque()  # (stamp_ns, tip_mm) for the vision-tip diagnostic
        self.frame_stamp: int | None = None
        self.frame_valid = False
        self.frame_reason: str | None = None
        self.valid_frame: tuple[int, np.ndarray] | None = None  # (stamp, beam) of the latest valid frame
        self.tip_discrepancy_um: float | None = None
        self.out_of_order_frames = 0
        self.bad_poses = 0

    # --- settings -----------------------------------------------------------------------------
    def configure(self, cfg: dict) -> None:
        """Another configuration (an algorithm's): a new estimator of its kind, on the current plane."""
        lag_ns = self.estimator.image_lag_ns
        self.config = cfg
        self.estimator = make_estimator(cfg)
        self.estimator.image_lag_ns = lag_ns
        if self.plan_plane is not None:
            self.estimator.set_normal(self.plan_plane.normal)

    def set_calibration(self, offset_mm, image_lag_s: float = 0.0) -> None:
        """New tool offset (eq. 3) and image lag: the learnt bias belonged to the old ones, so it is forgotten."""
        self.offset = vec3("offset_mm", offset_mm)
        lag = float(image_lag_s)
        if not (math.isfinite(lag) and abs(lag) < 0.1):
            raise ValueError(f"image_lag_s must be finite and under 0.1 s, got {image_lag_s!r}")
        self.estimator.image_lag_ns = int(round(lag * 1e9))
        self.estimator.reset()

    def set_plane(self, normal, point_mm) -> None:
        """The reconstructed plane at plan time (tracking moves it with the eye)."""
        self.plan_plane = Plane.make(vec3("normal", normal), vec3("point_mm", point_mm))
        self.estimator.reset()
        self.estimator.set_normal(self.plan_plane.normal)

    # --- geometry now -------------------------------------------------------------------------
    def plane(self, tracking: bool) -> Plane | None:
        if self.plan_plane is None:
            return None
        return self.plan_plane.transformed(self.T) if tracking else self.plan_plane

    def moved(self, pts: np.ndarray, tracking: bool) -> np.ndarray:
        if not tracking:
            return pts
        return pts @ self.T[:3, :3].T + self.T[:3, 3]

    def tracker_ok(self, now: int) -> bool:
        return (self.tracker_healthy and self.tracker_stamp_ns is not None
                and now - self.tracker_stamp_ns <= self.config["tracker_stale_after_s"] * 1e9)

    def restart_estimate(self) -> None:
        """Start the estimate again from the latest valid frame, where the estimator can (the paper's
        vision-only filter: position from that frame, velocity zero); the fused one keeps its bias."""
        if self.valid_frame is not None and hasattr(self.estimator, "restart"):
            self.estimator.restart(*self.valid_frame)

    def beam_visible(self, now: int) -> bool:
        return (self.frame_valid and self.valid_frame is not None and self.estimator.calibrated
                and now - self.valid_frame[0] <= self.config["beam_visible_max_age_s"] * 1e9)

    def moved_since_frame_mm(self, stamp_ns: int, normal) -> float:
        """How far (in-plane, mm) the poses say the beam has moved since the latest valid frame showed it
        (0 where the estimator keeps no pose history: the paper's vision-only filter)."""
        est = self.estimator
        if self.valid_frame is None or not hasattr(est, "geometric_at"):
            return 0.0
        then, now = est.geometric_at(self.valid_frame[0] - est.image_lag_ns), est.geometric_at(stamp_ns)
        if then is None or now is None:
            return 0.0
        return float(np.linalg.norm(project_onto_plane(now - then, normal)))

    # --- events -------------------------------------------------------------------------------
    def on_vision(self, frame_stamp_ns: int, beam_valid: bool, beam_mm, beam_reason: str | None = None,
                  tip_mm_or_None=None) -> None:
        """One vision result, stamped with its frame. Older-than-latest results are dropped."""
        frame_stamp_ns = int(frame_stamp_ns)
        if self.frame_stamp is not None and frame_stamp_ns <= self.frame_stamp:
            self.out_of_order_frames += 1
            return
        beam = None
        if beam_valid and beam_mm is not None:
            beam = np.asarray(beam_mm, dtype=float).reshape(-1)
            if beam.shape != (3,) or not np.all(np.isfinite(beam)):
                beam = None
        self.frame_stamp = frame_stamp_ns
        self.frame_valid = beam is not None
        self.frame_reason = None if beam is not None else (beam_reason or "invalid")
        if beam is not None:
            self.valid_frame = (frame_stamp_ns, beam)
            self.estimator.update(frame_stamp_ns, beam)
        if tip_mm_or_None is not None:
            self.tip_discrepancy_um = self._tip_gap_um(frame_stamp_ns, tip_mm_or_None)

    def _tip_gap_um(self, stamp_ns: int, vision_tip) -> float | None:
        if not self.tips:
            return None
        stamps = [s for s, _ in self.tips]
        i = min(bisect.bisect_left(stamps, stamp_ns), len(stamps) - 1)
        if i > 0 and abs(stamps[i - 1] - stamp_ns) < abs(stamps[i] - stamp_ns):
            i -= 1
        return float(np.linalg.norm(np.asarray(vision_tip, dtype=float) - self.tips[i][1]) * 1e3)

    def on_tracker(self, stamp_ns: int, T_4x4, healthy: bool) -> None:
        """The eye's rigid transform since the plan. A malformed transform counts as unhealthy."""
        T = np.asarray(T_4x4, dtype=float)
        ok = T.shape == (4, 4) and _is_rigid(T)
        if ok:
            self.T = T.copy()
        self.tracker_healthy = bool(healthy) and ok
        self.tracker_stamp_ns = int(stamp_ns)

    def on_pose(self, stamp_ns: int, p: np.ndarray, R: np.ndarray, tracking: bool):
        """One finite ASAP pose: the tip, its history, the depth and the beam predicted for this stamp.
        Returns (tip, beam estimate or None, plane now or None), or None for a pose that is not finite."""
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            self.bad_poses += 1  # a broken pose must neither move the tool nor fire
            return None
        self.now = stamp_ns
        tip = tip_from_pose(p, R, self.offset)
        self.tip = tip
        self.tips.append((stamp_ns, tip))
        while self.tips and self.tips[0][0] < stamp_ns - self.config["pose_history_s"] * 1e9:
            self.tips.popleft()
        plane = self.plane(tracking)
        if plane is not None:
            self.estimator.set_normal(plane.normal)
            est = self.estimator.predict(stamp_ns, beam_from_pose(p, R, self.offset, plane))
            try:
                self.d_tip = intersect_probe_with_plane(p, tip, plane.normal, plane.point_mm)[1]
            except NoIntersection:
                self.d_tip = None
        else:
            est, self.d_tip = None, None
        return tip, est, plane
