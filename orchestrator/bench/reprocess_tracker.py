"""The tracker's side of `micron reprocess`: the tracker node's per-frame behaviour on recorded
frames, compared with the recorded poses."""
from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from orchestrator.bench.reprocess_report import WORST_FRAMES, Spread, TrackerDiff, WorstFrame, _put_bounded
from protocol import messages as m


class _TrackerReplay:
    """TrackerNode's per-frame behaviour, with the comparison against the recorded poses."""

    def __init__(self):
        from services.tracker.tracker import Tracker   # only when the tracker is reprocessed
        self.tracker = Tracker()
        self.last_stamp: int | None = None
        self.awaiting: OrderedDict = OrderedDict()     # (stamp, seq) -> TrackerPose-like tuple
        self.orphans: OrderedDict = OrderedDict()      # recorded poses before their frame
        self.d = TrackerDiff()
        self.rows: dict[str, list] = {"xy": [], "th": [], "T": []}
        self.worst: list[WorstFrame] = []

    def on_calibration(self, cal: m.Calibration) -> None:
        self.tracker.set_calibration(cal.M_left, cal.M_right)

    def on_surface(self, surf: m.Surface) -> None:
        self.tracker.add_surface(surf.surface_id, surf.H)

    def on_plan(self, plan: m.Plan) -> None:
        self.tracker.set_reference(plan.stamp_ns, plan.surface_id)

    def on_frame(self, frame: m.CameraFrame) -> None:
        if self.last_stamp is not None and frame.stamp_ns < self.last_stamp:
            self.tracker.reset()
            self.orphans.clear()
        self.last_stamp = frame.stamp_ns
        self.d.frames += 1
        try:
            res = self.tracker.process(frame.image(), frame.stamp_ns, frame.seq)
            out = (np.asarray(res.T_3d, float), np.asarray(res.pose_2d, float), bool(res.lost), bool(res.healthy))
        except Exception:
            # node.on_frame answers a failed frame as lost, with the cascade's transform
            self.d.errors += 1
            out = (self.tracker.cascade.T.copy(), np.zeros(3), True, False)
        if not (np.all(np.isfinite(out[0])) and np.all(np.isfinite(out[1]))):
            out = (np.eye(4), np.zeros(3), True, False)   # what the node publishes when the codec refuses it
        k = (frame.stamp_ns, frame.seq)
        rec = self.orphans.pop(k, None)
        if rec is not None:
            self._compare(k, out, rec)
            return
        self.d.without_recorded += _put_bounded(self.awaiting, k, out)

    def on_pose(self, rec: m.TrackerPose) -> None:
        k = (rec.stamp_ns, rec.seq)
        out = self.awaiting.pop(k, None)
        if out is not None:
            self._compare(k, out, rec)
            return
        self.d.recorded_without_frames += _put_bounded(self.orphans, k, rec)

    def _compare(self, k, out, rec: m.TrackerPose) -> None:
        T, pose, lost, healthy = out
        d = self.d
        d.compared += 1
        notes = []
        if lost != rec.lost:
            d.lost_mismatch += 1
            notes.append(f"lost {rec.lost}->{lost}")
        if healthy != rec.healthy:
            d.healthy_mismatch += 1
            notes.append(f"healthy {rec.healthy}->{healthy}")
        if notes and len(d.state_mismatches) < WORST_FRAMES:
            d.state_mismatches.append(WorstFrame(k[0], k[1], 0.0, "; ".join(notes)))
        dxy = float(np.linalg.norm(pose[:2] - rec.pose_2d[:2]))
        # an angle difference wraps: -pi and pi are the same rotation
        dth = abs(math.remainder(float(pose[2] - rec.pose_2d[2]), 2 * math.pi))
        self.rows["xy"].append(dxy)
        self.rows["th"].append(math.degrees(dth))
        self.rows["T"].append(float(np.linalg.norm(T[:3, 3] - rec.T_3d[:3, 3])) * 1e3)
        self.worst.append(WorstFrame(k[0], k[1], dxy))
        if len(self.worst) > 4 * WORST_FRAMES:
            self.worst = sorted(self.worst, key=lambda x: -x.diff)[:WORST_FRAMES]

    def finish(self) -> TrackerDiff:
        d = self.d
        d.without_recorded += len(self.awaiting)
        d.recorded_without_frames += len(self.orphans)
        d.pose_xy_px, d.pose_theta_deg = Spread.of(self.rows["xy"]), Spread.of(self.rows["th"])
        d.T_translation_um = Spread.of(self.rows["T"])
        d.worst_pose_px = sorted(self.worst, key=lambda w: -w.diff)[:WORST_FRAMES]
        return d
