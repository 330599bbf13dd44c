"""Vision's side of `micron reprocess`: the vision node's per-frame behaviour on recorded frames,
compared with the recorded results."""
from __future__ import annotations

import copy
from collections import OrderedDict, deque

import numpy as np

from orchestrator.bench.reprocess_report import WORST_FRAMES, Spread, VisionDiff, WorstFrame, _put_bounded
from protocol import messages as m
from services.vision.pipeline import FramePairs, FramePipeline, PairResult, failed_pair

# the newest pairs keep their frames (2.9 MB a pair) for a re-run with a calibration vision set
# while they were in its queue: vision runs a frame or two behind the recorder
KEEP_FRAMES_PAIRS = 16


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
