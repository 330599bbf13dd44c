"""What the session is doing and how far it is, from the messages the orchestrator already hears.

Pure: the orchestrator calls `begin()` as each step starts, feeds `on_vision()` every vision result
and asks `snapshot()` when it publishes. A scan's samples are the frame pairs where vision found the
tip; a sweep's spots those where it found and triangulated the beam; each counted only inside the
program's own window of device time. The planned amount is the program's duration times the frame
rate measured from the results' stamps (not assumed), so it holds at any camera rate.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from protocol import messages as m

RATE_PAIRS = 30      # the frame rate is the median interval of the latest pairs


class ProgressTracker:
    def __init__(self) -> None:
        self.activity, self.unit, self.counting, self.duration_s = "", "", "", 0.0
        self.total = 0.0
        self.results: list[tuple[int, bool]] = []   # (stamp_ns, counted) since the step began
        self.stamps: deque[int] = deque(maxlen=RATE_PAIRS + 1)
        self.program_id = -1
        self.note = ""

    def begin(self, activity: str, unit: str = "", counting: str = "", duration_s: float = 0.0,
              program_id: int = -1, total: float = 0.0, note: str = "") -> None:
        """`counting`: 'tip' or 'beam' (count vision results in program `program_id`'s window), or ''."""
        self.activity, self.unit, self.counting, self.duration_s = activity, unit, counting, float(duration_s)
        self.program_id, self.total, self.note = program_id, float(total), note
        self.results = []

    def on_vision(self, res: m.VisionResult) -> None:
        if self.stamps and res.stamp_ns < self.stamps[-1]:
            self.stamps.clear()          # the device clock went back: a simulator reset
        self.stamps.append(res.stamp_ns)
        if self.counting:
            self.results.append((res.stamp_ns, bool(res.tip_valid if self.counting == "tip" else res.beam_valid)))

    def frame_hz(self) -> float:
        if len(self.stamps) < 3:
            return 0.0
        dt = np.median(np.diff(np.asarray(self.stamps, dtype=np.int64)))
        return 1e9 / dt if dt > 0 else 0.0

    def counts(self, ctrl: m.ControllerState | None) -> tuple[float, float]:
        """(done, total) of the current step."""
        if self.counting:
            if ctrl is None or ctrl.program_id != self.program_id or ctrl.program_start_ns < 0:
                return 0.0, self._planned()
            start = ctrl.program_start_ns
            end = start + int(self.duration_s * 1e9)
            done = sum(1 for stamp, ok in self.results if ok and start <= stamp <= end)
            return float(done), self._planned()
        if self.unit == "targets burnt" and ctrl is not None and ctrl.kind == "treat":
            return float(ctrl.burns_done), float(ctrl.planned)
        return 0.0, self.total

    def _planned(self) -> float:
        hz = self.frame_hz()
        return float(round(self.duration_s * hz)) if hz > 0 else 0.0

    def snapshot(self, stamp_ns: int, out_dir: str, phase: str, ctrl: m.ControllerState | None,
                 error_um: float) -> m.SessionProgress:
        done, total = self.counts(ctrl)
        return m.SessionProgress(stamp_ns=stamp_ns, out_dir=out_dir, phase=phase, activity=self.activity,
                                 unit=self.unit, done=done, total=total, error_um=float(error_um), note=self.note)
