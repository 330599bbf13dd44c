"""Calibration and reconstruction measured against simulator truth (issue 4's figures).

`TruthWatch` listens during a run: the truth at each trigger and vision's per-frame results, so the
beam's 3D error can be measured frame by frame. `evaluate` then compares the saved calibration and
the reconstructed plane with the truth.
"""
from __future__ import annotations

import math
import threading

import numpy as np

import protocol
from protocol import keys as K
from protocol import messages as m
from services import zconfig
from services.geometry.camera import project, triangulate


class TruthWatch:
    """Subscribe to sim/truth/state and vision/result for the duration of a `with` block."""

    def __init__(self, endpoint: str | None):
        self.endpoint = endpoint
        self.truth: dict[int, m.SimTruth] = {}
        self.vision: dict[int, m.VisionResult] = {}
        self.lock = threading.Lock()

    def _on(self, cls, store):
        def cb(sample):
            try:
                msg = protocol.decode(sample.payload.to_bytes(), cls, str(sample.key_expr))
            except protocol.DecodeError:
                return
            with self.lock:
                if msg.stamp_ns < max(store, default=-1):   # a reset: only the newest run counts
                    store.clear()
                store[msg.stamp_ns] = msg
        return cb

    def __enter__(self) -> "TruthWatch":
        self.session = zconfig.open_client(self.endpoint, identity="scoring")   # truth is scoring's alone
        self.subs = [self.session.declare_subscriber(K.key("sim/truth/state"), self._on(m.SimTruth, self.truth)),
                     self.session.declare_subscriber(K.key("vision/result"), self._on(m.VisionResult, self.vision))]
        return self

    def __exit__(self, *exc) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()

    def latest(self) -> m.SimTruth:
        with self.lock:
            return self.truth[max(self.truth)]

    def beam_errors_um(self, M_left: np.ndarray, M_right: np.ndarray) -> np.ndarray:
        """3D beam error per calibrated frame pair against the true hit point, vision's detections
        triangulated with the given (final) matrices."""
        with self.lock:
            rows = [(self.vision[s], self.truth[s]) for s in self.vision if s in self.truth]
        rows = [(v, t) for v, t in rows if v.beam_valid and v.calibrated]
        if not rows:
            return np.zeros(0)
        X = triangulate(np.asarray(M_left), np.asarray(M_right), np.array([v.beam_left_px for v, _ in rows]),
                        np.array([v.beam_right_px for v, _ in rows]))
        return np.linalg.norm(X - np.array([t.beam_mm for _, t in rows]), axis=1) * 1e3


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = abs(float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))))
    return math.degrees(math.acos(min(1.0, c)))


def evaluate(calibration: dict, surface: dict, truth: m.SimTruth, pattern_uv_mm: np.ndarray,
             centre_mm: np.ndarray) -> dict:
    """Offsets and plane against truth. `centre_mm`: where the pattern would be centred on the plane."""
    off = np.asarray(calibration["tip_offset_mm"], float)
    true_off = np.asarray(truth.tip_offset_mm, float)
    n = np.asarray(surface["normal"], float)
    p0 = np.asarray(surface["point_mm"], float)
    n_true = truth.eye_T[:3, 2]
    p_true = truth.eye_T[:3, 3]
    u = np.asarray(surface["axis_u"], float)
    v = np.cross(n, u)
    c = centre_mm - np.dot(centre_mm - p0, n) * n       # onto the estimated plane
    pts = c + pattern_uv_mm[:, :1] * u + pattern_uv_mm[:, 1:2] * v
    depth_um = np.abs((pts - p_true) @ n_true) * 1e3   # estimated plane vs true plane at the pattern
    return {
        "tip_offset_mm": off.tolist(),
        "truth": {"tip_offset_mm": true_off.tolist(), "normal": n_true.tolist(), "point_mm": p_true.tolist()},
        "tip_offset_error_um": float(np.linalg.norm(off - true_off) * 1e3),
        "tip_offset_error_xyz_um": ((off - true_off) * 1e3).tolist(),
        "plane": {"normal": n.tolist(), "point_mm": p0.tolist(), "normal_error_deg": angle_deg(n, n_true),
                  "depth_error_um": float(depth_um.max()), "depth_error_rms_um": float(np.sqrt(np.mean(depth_um ** 2)))},
    }


def tip_detector_error_px(tip_px: dict | None, watch) -> dict | None:
    """The tip detector's own error on the calibration scan: the detections the fit used against
    the true tip projected by the true cameras, as the same statistic as the reprojection error
    (mean Euclidean px over both images), plus the per-axis spread."""
    if not tip_px:
        return None
    with watch.lock:
        truth = dict(watch.truth)
    errs = []
    for stamp, xl, xr in zip(tip_px["stamp_ns"], tip_px["left"], tip_px["right"]):
        t = truth.get(stamp)
        if t is None:
            continue
        errs.append(np.concatenate([np.asarray(xl) - project(t.M_left, t.tip_mm[None])[0],
                                    np.asarray(xr) - project(t.M_right, t.tip_mm[None])[0]]))
    if not errs:
        return None
    e = np.array(errs).reshape(-1, 2)       # rows: left, right, left, ... (u, v)
    return {"mean_px": float(np.mean(np.linalg.norm(e, axis=1))), "std_uv_px": e.std(axis=0).tolist(),
            "bias_uv_px": e.mean(axis=0).tolist(), "frames": len(errs)}
