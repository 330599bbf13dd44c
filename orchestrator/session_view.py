"""A session's progress as a person reads it: the orchestrator's `session/progress` on a `Progress`.

Each of the session's activities (the services starting, the calibration scan, the solve, the
sweep, the plan, the treatment, the scoring) is one line: samples, spots or burns done of planned,
the running error in treatment, the time spent and the time left.
"""
from __future__ import annotations

import threading

from orchestrator.progress import Progress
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
