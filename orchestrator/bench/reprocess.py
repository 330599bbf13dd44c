"""Re-run vision (and the tracker) on a recording's frames and compare with what was recorded: the
core of `micron reprocess` (no Zenoh here), a regression check for algorithm changes.

Messages are walked in recorded order and fed the way the live nodes take them:

- vision (services/vision/node.py): left and right frames are paired by seq (a half pair 10 seqs
  old is dropped), each pair goes through one `FramePipeline` as it completes, and a device clock
  going back (`device/asap/pose`) forgets the detectors' hints and the half pairs. The device's
  poses and frames reach vision in the order they reach the recorder (one publisher), so that
  order is vision's. The calibration is not: vision sets it and then publishes it, so a
  `vision/result` recorded after a `vision/calibration` was computed with it, even for frames
  recorded before it (vision ran behind the recorder). Such a pair is triangulated again with that
  calibration (see _VisionReplay).
- tracker (services/tracker/node.py): every left frame, `vision/calibration`, `vision/surface` and
  `session/plan` go to one `Tracker` in recorded order; a left frame whose stamp goes back resets it.

Calibrations and surfaces are taken as recorded (computing them again would need the orchestrator's
requests). Each new output is matched with the recorded one of the same (stamp_ns, seq), and the
differences are summarised: median, p95, max, mismatch counts, worst frames.
"""
from __future__ import annotations

import copy
import math
import time
from collections import OrderedDict, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

import protocol
from protocol import messages as m
from protocol.codec import DecodeError
from services.recorder import reading
from services.recorder.mcap_writer import peek
from services.vision.pipeline import FramePairs, FramePipeline, PairResult, failed_pair

# the newest pairs keep their frames (2.9 MB a pair) for a re-run with a calibration vision set
# while they were in its queue: vision runs a frame or two behind the recorder
KEEP_FRAMES_PAIRS = 16
MAX_AWAITING = 256           # processed outputs kept for a recorded output that comes late
WORST_FRAMES = 5
LIMIT_READ_ON = 2000         # records read past --max-frames for the last pairs' results (~2 s of poses)
DEFAULT_TOLERANCE_PX = 0.05
PROGRESS_EVERY = 200         # records between progress callbacks (one per record would cost)


def _put_bounded(table, key, value) -> int:
    """Insert into a matching table, dropping its oldest entries beyond MAX_AWAITING; how many went."""
    table[key] = value
    dropped = 0
    while len(table) > MAX_AWAITING:
        table.popitem(last=False)
        dropped += 1
    return dropped


class BadRecording(Exception):
    """The file cannot be reprocessed (missing, not MCAP, or without frame pairs)."""


# ------------------------------------------------------------------------------------ the report

@dataclass
class Spread:
    """Median, 95th percentile and maximum of one difference over the compared frames."""
    n: int = 0
    median: float | None = None
    p95: float | None = None
    max: float | None = None

    @classmethod
    def of(cls, values: Iterable[float]) -> "Spread":
        v = np.asarray(list(values), float)
        if v.size == 0:
            return cls()
        return cls(int(v.size), float(np.median(v)), float(np.percentile(v, 95)), float(v.max()))


@dataclass
class WorstFrame:
    stamp_ns: int
    seq: int
    diff: float               # in the unit the list is named with
    note: str = ""


@dataclass
class VisionDiff:
    pairs: int = 0                      # frame pairs reprocessed
    compared: int = 0                   # of those, matched with a recorded vision/result
    without_recorded: int = 0           # reprocessed pairs with no recorded result
    recorded_without_frames: int = 0    # recorded results whose frames were not both recorded
    processing_errors: int = 0
    beam_valid_mismatch: int = 0
    beam_reason_mismatch: int = 0
    tip_valid_mismatch: int = 0
    calibrated_mismatch: int = 0
    beam_left_px: Spread = field(default_factory=Spread)
    beam_right_px: Spread = field(default_factory=Spread)
    beam_mm_um: Spread = field(default_factory=Spread)
    tip_left_px: Spread = field(default_factory=Spread)
    tip_right_px: Spread = field(default_factory=Spread)
    beyond_tolerance: int = 0           # pairs whose beam moved more than the tolerance (either image)
    worst_beam_px: list[WorstFrame] = field(default_factory=list)
    validity_mismatches: list[WorstFrame] = field(default_factory=list)   # the first few


@dataclass
class TrackerDiff:
    frames: int = 0
    compared: int = 0
    without_recorded: int = 0
    recorded_without_frames: int = 0
    errors: int = 0
    lost_mismatch: int = 0
    healthy_mismatch: int = 0
    pose_xy_px: Spread = field(default_factory=Spread)
    pose_theta_deg: Spread = field(default_factory=Spread)
    T_translation_um: Spread = field(default_factory=Spread)
    worst_pose_px: list[WorstFrame] = field(default_factory=list)
    state_mismatches: list[WorstFrame] = field(default_factory=list)


@dataclass
class ReprocessReport:
    path: str
    complete: bool
    stopped_at: str                     # why a cut-short file was read only so far ('' when complete)
    duration_s: float
    tolerance_px: float
    vision: VisionDiff
    tracker: TrackerDiff | None         # None: not run (--no-tracker, or no tracker/pose recorded)
    tracker_note: str = ""
    calibrations: int = 0
    surfaces: int = 0
    plans: int = 0
    clock_resets: int = 0
    rejected: int = 0                   # recorded samples that do not decode (dropped, as a node would)
    max_frames: int | None = None
    stopped_early: bool = False         # --max-frames reached: the rest of the file was not reprocessed
    wall_s: float = 0.0

    @property
    def passed(self) -> bool:
        """Every compared beam within the tolerance and the beam validity the same everywhere."""
        v = self.vision
        return v.compared > 0 and v.beam_valid_mismatch == 0 and v.beyond_tolerance == 0

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "passed": self.passed}


# ------------------------------------------------------------------------------------ vision

def _vec(a: np.ndarray | None, n: int) -> np.ndarray:
    return np.zeros(n) if a is None else np.asarray(a, float)


class _Processed:
    """A reprocessed pair waiting for its recorded result."""
    __slots__ = ("res", "calibrated", "cal_index", "rerun")

    def __init__(self, res: PairResult, calibrated: bool, cal_index: int, rerun):
        self.res, self.calibrated, self.cal_index = res, calibrated, cal_index
        self.rerun = rerun      # (pipeline before the pair, left, right) while kept, else None


class _VisionReplay:
    """VisionNode's per-frame behaviour, with the comparison against the recorded results.

    Pairs go through the pipeline as they complete, in recorded order: the device's poses and frames
    reach vision in the order they reach the recorder (one publisher), so the hints and the resets
    follow exactly. Only the calibration is vision's own doing: when a pair's recorded result comes
    after a calibration its frames came before (vision ran behind the recorder), the pair is run
    again from the pipeline's state before it with that calibration (the detections are the same,
    only the triangulation changes).
    """

    def __init__(self, tolerance_px: float):
        self.pipeline = FramePipeline()
        self.tol_px = tolerance_px
        self.pairs = FramePairs()
        self.awaiting: OrderedDict = OrderedDict()   # (stamp, seq) -> _Processed, oldest first
        self.orphans: OrderedDict = OrderedDict()    # (stamp, seq) -> (VisionResult, cal index) before its frames
        self.kept: deque = deque()                   # the awaiting pairs that still hold their frames
        self.calibrations: list[m.Calibration] = []
        self.last_pose_ns = -1
        self.d = VisionDiff()
        self.rows: dict[str, list] = {k: [] for k in ("bl", "br", "mm", "tl", "tr")}
        self.worst: list[WorstFrame] = []

    # ---------------------------------------------------------------- inputs
    def on_pose_stamp(self, stamp_ns: int) -> bool:
        """node.on_pose: a clock going back is a new run (node.reset). True when it reset."""
        went_back = stamp_ns < self.last_pose_ns
        if went_back:
            self.pairs.clear()
            self.orphans.clear()      # a result of the new run is matched with the new run's frames
            self.pipeline.forget()
        self.last_pose_ns = stamp_ns
        return went_back

    def on_calibration(self, cal: m.Calibration) -> None:
        self.calibrations.append(cal)
        self.pipeline.set_calibration(cal.M_left, cal.M_right, cal.tip_offset_mm)

    def on_frame(self, frame: m.CameraFrame, side: str) -> None:
        """node.on_frame: the same pairing (FramePairs)."""
        pair = self.pairs.add(frame, side)
        if pair is None:
            return
        left, right = pair
        self._process(left, right)

    def on_result(self, rec: m.VisionResult) -> None:
        k = (rec.stamp_ns, rec.seq)
        cal_index = len(self.calibrations) - 1
        got = self.awaiting.pop(k, None)
        if got is None:
            # recorded before its frames (the recorder got them late): matched when they come
            self.d.recorded_without_frames += _put_bounded(self.orphans, k, (rec, cal_index))
            return
        if got.cal_index != cal_index and got.rerun is not None:
            before, left, right = got.rerun
            res, calibrated = self._run(before, left, right, cal_index)
            got = _Processed(res, calibrated, cal_index, None)
        self._compare(k, got, rec)

    def finish(self) -> VisionDiff:
        d = self.d
        d.without_recorded += len(self.awaiting)
        d.recorded_without_frames += len(self.orphans)
        self.awaiting.clear()
        self.orphans.clear()
        self.kept.clear()
        d.beam_left_px, d.beam_right_px = Spread.of(self.rows["bl"]), Spread.of(self.rows["br"])
        d.beam_mm_um = Spread.of(self.rows["mm"])
        d.tip_left_px, d.tip_right_px = Spread.of(self.rows["tl"]), Spread.of(self.rows["tr"])
        d.worst_beam_px = sorted(self.worst, key=lambda w: -w.diff)[:WORST_FRAMES]
        return d

    # ---------------------------------------------------------------- processing
    def _run(self, pipeline: FramePipeline, left: m.CameraFrame, right: m.CameraFrame,
             cal_index: int | None = None) -> tuple[PairResult, bool]:
        """node.process on `pipeline` (with calibration `cal_index` if given): (result, calibrated).

        An index of -1 (no calibration yet) leaves the pipeline's own: a result recorded before the
        first calibration whose frames came after it cannot be told apart, and shows as differing."""
        if cal_index is not None and cal_index >= 0:
            c = self.calibrations[cal_index]
            pipeline.set_calibration(c.M_left, c.M_right, c.tip_offset_mm)
        try:
            res = pipeline.process(left.image(), right.image())
        except Exception:
            # node.process: a failure is an invalid beam with its reason, and the run goes on
            self.d.processing_errors += 1
            res = failed_pair()
        return res, pipeline.calibrated

    def _process(self, left: m.CameraFrame, right: m.CameraFrame) -> None:
        k = (left.stamp_ns, left.seq)
        self.d.pairs += 1
        orphan = self.orphans.pop(k, None)
        latest = len(self.calibrations) - 1
        if orphan is not None:
            rec, cal_index = orphan
            if cal_index == latest:
                res, calibrated = self._run(self.pipeline, left, right)
            else:
                # computed with the calibration in force when its result was recorded: the hints
                # go on from this run as they would have, the calibration stays the latest
                before = copy.deepcopy(self.pipeline)
                res, calibrated = self._run(before, left, right, cal_index)
                self._run(self.pipeline, left, right)
            self._compare(k, _Processed(res, calibrated, cal_index, None), rec)
            return
        before = copy.deepcopy(self.pipeline)     # a few small arrays: hints and matrices
        res, calibrated = self._run(self.pipeline, left, right)
        got = _Processed(res, calibrated, latest, (before, left, right))
        # only the newest pairs keep their frames for a re-run: vision runs a frame or two behind
        self.kept.append(got)
        if len(self.kept) > KEEP_FRAMES_PAIRS:
            self.kept.popleft().rerun = None
        self.d.without_recorded += _put_bounded(self.awaiting, k, got)

    def _compare(self, k, got: _Processed, rec: m.VisionResult) -> None:
        d = self.d
        res, calibrated = got.res, got.calibrated
        d.compared += 1
        stamp, seq = k
        notes = []
        if res.beam_valid != rec.beam_valid:
            d.beam_valid_mismatch += 1
            notes.append(f"beam_valid {rec.beam_valid}->{res.beam_valid} ({rec.beam_reason}->{res.beam_reason})")
        if res.beam_reason != rec.beam_reason:
            d.beam_reason_mismatch += 1
        if res.tip_valid != rec.tip_valid:
            d.tip_valid_mismatch += 1
            notes.append(f"tip_valid {rec.tip_valid}->{res.tip_valid}")
        if calibrated != rec.calibrated:
            d.calibrated_mismatch += 1
            notes.append(f"calibrated {rec.calibrated}->{calibrated}")
        if notes and len(d.validity_mismatches) < WORST_FRAMES:
            d.validity_mismatches.append(WorstFrame(stamp, seq, 0.0, "; ".join(notes)))
        if res.beam_valid and rec.beam_valid:
            dl = float(np.linalg.norm(_vec(res.beam_left_px, 2) - rec.beam_left_px))
            dr = float(np.linalg.norm(_vec(res.beam_right_px, 2) - rec.beam_right_px))
            self.rows["bl"].append(dl)
            self.rows["br"].append(dr)
            worst = max(dl, dr)
            if worst > self.tol_px:
                d.beyond_tolerance += 1
            self._keep_worst(WorstFrame(stamp, seq, worst))
            if calibrated and rec.calibrated and res.beam_mm is not None:
                self.rows["mm"].append(float(np.linalg.norm(res.beam_mm - rec.beam_mm)) * 1e3)
        if res.tip_valid and rec.tip_valid:
            self.rows["tl"].append(float(np.linalg.norm(_vec(res.tip_left_px, 2) - rec.tip_left_px)))
            self.rows["tr"].append(float(np.linalg.norm(_vec(res.tip_right_px, 2) - rec.tip_right_px)))

    def _keep_worst(self, w: WorstFrame) -> None:
        self.worst.append(w)
        if len(self.worst) > 4 * WORST_FRAMES:
            self.worst = sorted(self.worst, key=lambda x: -x.diff)[:WORST_FRAMES]


# ------------------------------------------------------------------------------------ tracker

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


# ------------------------------------------------------------------------------------ the walk

RELEVANT = ("device/camera/left", "device/camera/right", "device/asap/pose", "vision/result",
            "vision/calibration", "vision/surface", "session/plan", "tracker/pose")


def _pose_stamp(payload: bytes) -> int | None:
    """A pose's stamp without decoding the rest (1 kHz of poses; only the stamp matters to vision)."""
    return peek(payload)[1]


def reprocess(path: str | Path, tracker: bool = True, tolerance_px: float = DEFAULT_TOLERANCE_PX,
              max_frames: int | None = None, on_progress=None) -> ReprocessReport:
    """Re-run vision (and the tracker) on the recording at `path`; see the module's doc.
    `on_progress(done, total)`: messages read of the file's relevant ones (total 0 when not known)."""
    t0 = time.monotonic()
    path = Path(path)
    if not path.is_file():
        raise BadRecording(f"no such file {path}")
    try:
        info = reading.info(path)
    except reading.NotMcap as exc:
        raise BadRecording(str(exc)) from None
    except Exception as exc:  # a header that does not parse
        raise BadRecording(f"cannot read {path}: {type(exc).__name__}: {exc}") from None
    ns = info.namespace or reading.namespace_of(path)
    rel_of = {f"{ns}/{rel}": rel for rel in RELEVANT}
    has = {rel_of[t] for t in info.channels if t in rel_of}
    if not {"device/camera/left", "device/camera/right"} <= has:
        raise BadRecording(f"{path}: no camera frames recorded under {ns}/device/camera/*"
                           + ("" if info.complete else f" (file cut short: {info.stopped_at})"))
    if "vision/result" not in has:
        raise BadRecording(f"{path}: no {ns}/vision/result recorded: nothing to compare with")
    run_tracker = tracker and "tracker/pose" in has
    note = "" if run_tracker else ("not run (--no-tracker)" if not tracker else "no tracker/pose recorded")

    vision = _VisionReplay(tolerance_px)
    trk = _TrackerReplay() if run_tracker else None
    report = ReprocessReport(str(path), info.complete, "" if info.complete else info.stopped_at,
                             info.duration_s, tolerance_px, vision.d, None, note, max_frames=max_frames)
    classes = {"device/camera/left": m.CameraFrame, "device/camera/right": m.CameraFrame,
               "vision/result": m.VisionResult, "vision/calibration": m.Calibration,
               "vision/surface": m.Surface, "session/plan": m.Plan, "tracker/pose": m.TrackerPose}
    limited, after = False, 0      # --max-frames reached; records read since
    total = sum(c.messages for t, c in info.channels.items() if t in rel_of)
    for n_read, rec in enumerate(reading.messages(path, topics=lambda t: t in rel_of), 1):
        if on_progress is not None and n_read % PROGRESS_EVERY == 0:
            on_progress(n_read, total)
        rel = rel_of[rec.topic]
        if rel == "device/asap/pose":
            stamp = _pose_stamp(rec.data)
            if stamp is not None and vision.on_pose_stamp(stamp):
                report.clock_resets += 1
            continue
        try:
            msg = protocol.decode(rec.data, classes[rel], rec.topic)
        except DecodeError:
            report.rejected += 1   # a node drops a malformed sample: so does the replay
            continue
        if rel == "device/camera/left" or rel == "device/camera/right":
            if limited:
                continue
            side = rel.rsplit("/", 1)[1]
            if trk is not None and side == "left" and msg.camera == "left":
                trk.on_frame(msg)
            vision.on_frame(msg, side)
        elif rel == "vision/result":
            vision.on_result(msg)
        elif rel == "vision/calibration":
            report.calibrations += 1
            vision.on_calibration(msg)
            if trk is not None:
                trk.on_calibration(msg)
        elif rel == "vision/surface":
            report.surfaces += 1
            if trk is not None:
                trk.on_surface(msg)
        elif rel == "session/plan":
            report.plans += 1
            if trk is not None:
                trk.on_plan(msg)
        elif rel == "tracker/pose" and trk is not None:
            trk.on_pose(msg)
        if limited:
            after += 1
            # the results of the last pairs come a little later: read on until they have
            if (not vision.awaiting and (trk is None or not trk.awaiting)) or after > LIMIT_READ_ON:
                break
        elif max_frames is not None and vision.d.pairs >= max_frames:
            limited = report.stopped_early = True
    if limited:
        # what was still in flight at the limit is not counted as unmatched
        vision.awaiting.clear()
        vision.orphans.clear()
        if trk is not None:
            trk.awaiting.clear()
            trk.orphans.clear()
    report.vision = vision.finish()
    if trk is not None:
        report.tracker = trk.finish()
    report.wall_s = time.monotonic() - t0
    return report


# ------------------------------------------------------------------------------------ printing

def _f(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _table(rows: list[tuple[str, Spread]]) -> list[str]:
    head = ("difference", "n", "median", "p95", "max")
    body = [(name, str(s.n), _f(s.median), _f(s.p95), _f(s.max)) for name, s in rows]
    w = [max(len(r[i]) for r in body + [head]) for i in range(5)]
    fmt = "  {:<%d}  {:>%d}  {:>%d}  {:>%d}  {:>%d}" % tuple(w)
    return [fmt.format(*head)] + [fmt.format(*r) for r in body]


def _agree(n: int, mismatched: int) -> str:
    return f"{n - mismatched}/{n}" + (f"  ({mismatched} differ)" if mismatched else "")


def format_report(r: ReprocessReport) -> str:
    v = r.vision
    state = "complete (footer and summary)" if r.complete else \
        f"no footer: read up to the last whole chunk ({r.stopped_at})"
    lines = [
        f"File:          {r.path}",
        f"State:         {state}",
        f"Duration:      {r.duration_s:.3f} s recorded",
        f"Inputs:        {r.calibrations} calibrations, {r.surfaces} surfaces, {r.plans} plans, "
        f"{r.clock_resets} clock resets, {r.rejected} undecodable samples "
        "(calibrations and surfaces as recorded, not recomputed)",
    ]
    if r.stopped_early:
        lines.append(f"Limit:         stopped after {r.max_frames} frame pairs (--max-frames); the rest not checked")
    lines += [
        "",
        f"Vision:        {v.pairs} frame pairs reprocessed, {v.compared} compared with vision/result "
        f"({v.without_recorded} without a recorded result, {v.recorded_without_frames} results without frames, "
        f"{v.processing_errors} processing errors)",
        f"  beam_valid agree   {_agree(v.compared, v.beam_valid_mismatch)}",
        f"  beam_reason agree  {_agree(v.compared, v.beam_reason_mismatch)}",
        f"  tip_valid agree    {_agree(v.compared, v.tip_valid_mismatch)}",
        f"  calibrated agree   {_agree(v.compared, v.calibrated_mismatch)}",
    ]
    lines += _table([("beam_left_px", v.beam_left_px), ("beam_right_px", v.beam_right_px),
                     ("beam_mm_um", v.beam_mm_um), ("tip_left_px", v.tip_left_px),
                     ("tip_right_px", v.tip_right_px)])
    lines.append(f"  beam beyond {r.tolerance_px:g} px: {v.beyond_tolerance} pairs")
    if v.worst_beam_px and v.worst_beam_px[0].diff > 0:
        lines.append("  worst beam pairs (max of left and right, px): " + ", ".join(
            f"seq {w.seq} @ {w.stamp_ns} ns: {w.diff:.4f}" for w in v.worst_beam_px))
    for w in v.validity_mismatches:
        lines.append(f"  differs: seq {w.seq} @ {w.stamp_ns} ns: {w.note}")
    lines.append("")
    t = r.tracker
    if t is None:
        lines.append(f"Tracker:       {r.tracker_note}")
    else:
        lines += [
            f"Tracker:       {t.frames} left frames reprocessed, {t.compared} compared with tracker/pose "
            f"({t.without_recorded} without a recorded pose, {t.recorded_without_frames} poses without frames, "
            f"{t.errors} errors)",
            f"  lost agree         {_agree(t.compared, t.lost_mismatch)}",
            f"  healthy agree      {_agree(t.compared, t.healthy_mismatch)}",
        ]
        lines += _table([("pose_2d_xy_px", t.pose_xy_px), ("pose_2d_theta_deg", t.pose_theta_deg),
                         ("T_3d_translation_um", t.T_translation_um)])
        if t.worst_pose_px and (t.worst_pose_px[0].diff > 0):
            lines.append("  worst frames (pose_2d xy, px): " + ", ".join(
                f"seq {w.seq} @ {w.stamp_ns} ns: {w.diff:.4f}" for w in t.worst_pose_px))
        for w in t.state_mismatches:
            lines.append(f"  differs: seq {w.seq} @ {w.stamp_ns} ns: {w.note}")
    lines.append("")
    if r.passed:
        verdict = f"SAME: every beam within {r.tolerance_px:g} px of the recording and beam validity agrees"
    elif v.compared == 0:
        verdict = "DIFFERENT: no frame pair could be compared with a recorded result"
    else:
        verdict = (f"DIFFERENT: {v.beyond_tolerance} pairs with the beam beyond {r.tolerance_px:g} px, "
                   f"{v.beam_valid_mismatch} with beam validity changed")
    lines += [f"Verdict:       {verdict}", f"Wall time:     {r.wall_s:.1f} s"]
    return "\n".join(lines)
