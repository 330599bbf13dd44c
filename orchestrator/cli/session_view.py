"""A session's progress as a person reads it: the orchestrator's `session/progress` on a `Progress`.

Each of the session's activities (the services starting, the calibration scan, the solve, the
sweep, the plan, the treatment, the scoring) is one line: samples, spots or burns done of planned,
the running error in treatment, the time spent and the time left.
"""
from __future__ import annotations

import threading

from orchestrator.cli.progress import Progress
from protocol import messages as m


def progress_fields(p: m.SessionProgress) -> tuple[str, str, float, float | None, str, str]:
    """(key, label, done, total, unit, note) of one progress message."""
    note = p.note
    if p.error_um >= 0:
        note = (note + "  " if note else "") + f"mean error {p.error_um:.1f} um"
    label = f"{p.phase:<11} {p.activity}".rstrip()
    # keyed by the activity alone: the phase moves on (a state published) a moment before the
    # next activity begins, and that moment is not a new line
    return p.activity, label, p.done, (p.total or None), p.unit, note


class SessionView:
    """`with SessionView() as v`: `v.services(...)` while the processes start, then `v.on_progress`
    and `v.on_state` from the session's subscribers (any thread)."""

    def __init__(self, progress: Progress | None = None) -> None:
        self.progress = progress if progress is not None else Progress()
        self.lock = threading.Lock()
        self.updates = 0

    def __enter__(self) -> "SessionView":
        self.progress.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        with self.lock:
            self.progress.__exit__(exc_type, exc, tb)

    def services(self, heard: int, expected: int) -> None:
        with self.lock:
            self.progress.update("services", "starting    the services", heard, expected, "heartbeats")
            if heard >= expected:
                self.progress.finish("services")

    def on_progress(self, p: m.SessionProgress) -> None:
        key, label, done, total, unit, note = progress_fields(p)
        with self.lock:
            self.updates += 1
            if key in self.progress.activities:
                label = self.progress.activities[key].label
            self.progress.update(key, label, done, total, unit, note)

    def on_state(self, st: m.SessionState) -> None:
        with self.lock:
            if st.phase in ("done", "aborted") and self.progress.current is not None:
                self.progress.finish(self.progress.current)

    def print(self, text: str) -> None:
        with self.lock:
            self.progress.print(text)


class BenchView:
    """A bench's progress: runs done of planned on one line, with the current run's phase and
    activity beside it. Passed to each `run_session` (as `args.view`); the bench owns the display."""

    def __init__(self, progress: Progress, planned: int) -> None:
        self.progress, self.planned = progress, planned
        self.lock = threading.Lock()
        self.done = 0
        self.current = ""

    def __enter__(self) -> "BenchView":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        pass

    def start_run(self, name: str) -> None:
        with self.lock:
            self.current = name
            self._show("starting")

    def end_run(self) -> None:
        with self.lock:
            self.done += 1
            self._show("")

    def _show(self, what: str) -> None:
        note = f"now {self.current}: {what}" if what and self.done < self.planned else ""
        self.progress.update("bench", "bench       runs", self.done, self.planned, "runs", note)

    def services(self, heard: int, expected: int) -> None:
        with self.lock:
            self._show(f"starting the services {heard}/{expected}")

    def on_progress(self, p: m.SessionProgress) -> None:
        _, _, done, total, unit, note = progress_fields(p)
        amount = (f" {done:.0f}/{total:.0f} {unit}" if total else "") + (f" {note}" if note else "")
        with self.lock:
            self._show(f"{p.phase} {p.activity}{amount}")

    def on_state(self, st: m.SessionState) -> None:
        pass

    def print(self, text: str) -> None:
        with self.lock:
            self.progress.print(text)
