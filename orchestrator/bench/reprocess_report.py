"""What `micron reprocess` reports: the differences between reprocessed and recorded outputs
(spreads, mismatch counts, worst frames), the matching tables both replays keep, and the printout.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Iterable

import numpy as np

MAX_AWAITING = 256           # processed outputs kept for a recorded output that comes late
WORST_FRAMES = 5


def _put_bounded(table, key, value) -> int:
    """Insert into a matching table, dropping its oldest entries beyond MAX_AWAITING; how many went."""
    table[key] = value
    dropped = 0
    while len(table) > MAX_AWAITING:
        table.popitem(last=False)
        dropped += 1
    return dropped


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
