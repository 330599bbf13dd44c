"""Scoring node: a session's errors from simulator truth and from the post-operative image.

The one service that reads `sim/truth/**`: it exists only beside a simulator, and nothing it
publishes feeds back into the control loop. The recorder does not hear truth, so scoring keeps what
it read in the session's folder: `<out_dir>/truth.mcap` (the samples as received, in the recorder's
format), beside the recorder's session.mcap, score.json and postop.png. Offline checks that compare
an estimate with truth (orchestrator/bench: beam_check, tracker_check) read the two files together
(services/recorder/reading.run_messages).
"""
from __future__ import annotations

import json
import logging
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

import protocol
from protocol import messages as m
from protocol.codec import DecodeError
from protocol.summary import summarize
from services.node import Node, serve
from services.recorder.service import Recorder
from services.scoring import core
from services.scoring.photo import score_photo, view_errors_um

TRUTH_FILE = "truth.mcap"

log = logging.getLogger("micron.scoring")


class TruthSample:
    """A truth sample as received (kept for truth.mcap) and decoded (for the score)."""
    __slots__ = ("key", "payload", "recv_ns", "msg")

    def __init__(self, key: str, payload: bytes, recv_ns: int, msg):
        self.key, self.payload, self.recv_ns, self.msg = key, payload, recv_ns, msg


class ScoringNode:
    def __init__(self, node: Node):
        self.node = node
        self.truth: deque = deque(maxlen=120)   # (stamp_ns, eye_T) at recent triggers
        self.plan: m.Plan | None = None
        self.session = core.SessionScore()
        self.burn_of_target: dict[int, int] = {}
        self.out_dir = ""
        self.requested = -1
        # truth goes into a file only inside the orchestrator's folder of a session, never elsewhere
        self.truth_file = Recorder(node.ns, include=["sim/truth/**"], frames="raw", default_dir=None,
                                   file_name=TRUTH_FILE, on_reject=node.reject)
        node.allow_truth = True
        self.subscribe_truth("sim/truth/state", m.SimTruth, lambda t: self.truth.append((t.stamp_ns, t.eye_T)))
        self.subscribe_truth("sim/truth/burn", m.SimBurn, self.on_burn)
        self.subscribe_truth("sim/truth/postop", m.SimPostop, self.on_postop)
        node.subscribe("session/plan", self.on_plan)
        node.subscribe("session/state", self.on_state)
        # the software's own camera matrix and plane: the photograph is registered through them
        self.calibration: m.Calibration | None = None
        self.surface: m.Surface | None = None
        self.photo_summary: dict = {}
        node.subscribe("vision/calibration", lambda c: setattr(self, "calibration", c))
        node.subscribe("vision/surface", lambda s: setattr(self, "surface", s))

    def subscribe_truth(self, rel: str, cls, handler) -> None:
        """Decoded for the score and kept as received for truth.mcap (a malformed sample is rejected and
        counted like any other, and not kept)."""
        node = self.node

        def on_sample(sample: zenoh.Sample) -> None:
            recv_ns = time.time_ns()
            k, payload = str(sample.key_expr), sample.payload.to_bytes()
            try:
                msg = protocol.decode(payload, cls, k)
            except DecodeError as exc:
                node.reject(k, exc)
                return
            node.inbox.put((k, TruthSample(k, payload, recv_ns, msg), lambda ts: self.on_truth(ts, handler)))

        node.subscribe_raw(rel, on_sample)

    def on_truth(self, ts: TruthSample, handler) -> None:
        self.truth_file.on_sample(ts.key, ts.payload, ts.recv_ns)
        handler(ts.msg)

    def eye_T_at(self, stamp_ns: int) -> np.ndarray:
        best = None
        for stamp, T in self.truth:
            if stamp <= stamp_ns or best is None:
                best = T
        return np.eye(4) if best is None else best

    def on_plan(self, plan: m.Plan) -> None:
        self.plan = plan
        targets_mm = np.array([t.p_mm for t in plan.targets]).reshape(-1, 3)
        self.session = core.SessionScore(plan.plan_id, [t.target_id for t in plan.targets], targets_mm,
                                         self.eye_T_at(plan.stamp_ns), [t.uv_mm for t in plan.targets])
        self.burn_of_target = {}    # target id -> the burn scored for it (the photograph's truth)
        self.publish()

    def on_burn(self, burn: m.SimBurn) -> None:
        if self.plan is not None and self.session.add_burn(burn.target_id, burn.center_mm, burn.center_eye_mm,
                                                           burn.normal_eye):
            self.burn_of_target[int(burn.target_id)] = int(burn.burn_id)
            self.publish()

    def on_state(self, st: m.SessionState) -> None:
        self.out_dir = st.out_dir
        # opens truth.mcap as a session starts, closes it as it ends (the state itself is not kept)
        self.truth_file.on_sample(self.node.key("session/state"), st.encode(), time.time_ns())
        if st.phase == "report" and self.plan is not None and self.requested != self.plan.plan_id:
            self.requested = self.plan.plan_id
            self.node.publish("sim/cmd/postop", m.SimPostopRequest(request_id=self.plan.plan_id))

    def on_postop(self, img: m.SimPostop) -> None:
        if self.plan is None or img.request_id != self.plan.plan_id:
            return
        image = np.frombuffer(img.data, np.uint8).reshape(img.height_px, img.width_px, 3)
        path = Path(self.out_dir) / "postop.png" if self.out_dir else None
        self.session.score_image(image, img.origin_mm, img.mm_per_px, path)
        self.photo_summary = self.score_photo(img)
        if self.out_dir:
            Path(self.out_dir, "score.json").write_text(json.dumps(self.session.to_dict(), indent=2))
        self.publish(postop_png=str(path or ""))

    def score_photo(self, img: m.SimPostop) -> dict:
        """The lab's score from the photograph (services/scoring/photo.py), or why there is none."""
        if not img.photo_data:
            return {}
        if self.calibration is None or self.surface is None:
            return {"missing": "no calibration or surface from vision to register the photograph with"}
        photo = np.frombuffer(img.photo_data, np.uint8).reshape(img.photo_height_px, img.photo_width_px, 3)
        targets = np.array([t.p_mm for t in self.plan.targets]).reshape(-1, 3)
        s = self.surface
        res = score_photo(photo, self.calibration.M_left, s.point_mm, s.axis_u, s.axis_v, targets,
                          Path(self.out_dir) / "postop-photo.png" if self.out_dir else None)
        errors = [None if not np.isfinite(e) else float(e) for e in res.errors_um]
        out = {**res.summary.as_dict(), "errors_um": errors, "calibration_id": self.calibration.calibration_id,
               "surface_id": s.surface_id}
        if img.photo_burn_px is not None and len(img.photo_burn_ids) == len(img.photo_burn_px):
            # the same measure at the burns' true centres: the photograph's error without the detector
            px_of = dict(zip(img.photo_burn_ids, np.asarray(img.photo_burn_px, float)))
            px = np.array([px_of.get(self.burn_of_target.get(t.target_id, -1), (np.nan, np.nan))
                           for t in self.plan.targets]).reshape(-1, 2)
            true_err = view_errors_um(px, self.calibration.M_left, s.point_mm, s.axis_u, s.axis_v, targets)
            out["true_centres"] = {**summarize(true_err).as_dict(),
                                   "errors_um": [None if not np.isfinite(e) else float(e) for e in true_err]}
        return out

    def publish(self, postop_png: str = "") -> None:
        s = self.session
        self.node.publish("scoring/result", m.Score(
            plan_id=s.plan_id, summary=s.summary(), image_summary=s.image_summary or {},
            targets=[m.TargetScore(target_id=t.target_id, target_mm=t.target_mm,
                                   burn_mm=t.burn_mm if t.burn_mm is not None else np.zeros(3),
                                   burn_uv_mm=t.burn_uv_mm if t.burn_uv_mm is not None else np.zeros(2),
                                   burnt=t.burn_mm is not None,
                                   error_um=float(t.error_um) if t.error_um is not None else -1.0,
                                   image_error_um=float(t.image_error_um) if t.image_error_um is not None else -1.0)
                     for t in s.targets],
            postop_png=postop_png, photo_summary=self.photo_summary))


def main(argv: list[str]) -> int:
    node = Node("scoring")
    scoring = ScoringNode(node)

    def body(n: Node) -> None:
        try:
            n.run(on_idle=scoring.truth_file.tick)
        finally:
            scoring.truth_file.close()

    return serve(node, body)
