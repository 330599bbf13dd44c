"""Progress a person can read: what is being done, how far it is and the time left.

One `Progress` per command. Each activity (a calibration scan, a sweep, a treatment, a bench's runs,
a file's messages) is keyed; `update(key, label, done, total, unit, note)` moves it on. On a terminal
this is a live rich display, one line per activity (finished ones stay, with their figures); when
the output is not a terminal (CI, a log file) it is plain lines, one when an activity starts or ends
and at most one per `interval_s` while it runs, with no terminal control codes.
`MICRON_PROGRESS=live|plain|off` overrides the choice; `MICRON_PROGRESS_INTERVAL_S` the plain rate.
"""
from __future__ import annotations

import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field

PLAIN_INTERVAL_S = 5.0     # a log gains a line every few seconds at most, per running activity
STILL_FACTOR = 6          # with nothing new, a plain line every 6 intervals (30 s) says it is still going
ETA_WINDOW_S = 20.0        # the rate behind the estimate: recent enough to follow a phase's changes


def format_duration(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds < 0:
        return "--:--"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


class RateEstimate:
    """Time left from the recent rate of `done` (units per wall second) over a sliding window."""

    def __init__(self, window_s: float = ETA_WINDOW_S) -> None:
        self.window_s = window_s
        self.samples: deque[tuple[float, float]] = deque()

    def add(self, t_s: float, done: float) -> None:
        if self.samples and done < self.samples[-1][1]:
            self.samples.clear()          # counted again from the start: the old rate means nothing
        self.samples.append((t_s, done))
        while len(self.samples) > 2 and t_s - self.samples[1][0] >= self.window_s:
            self.samples.popleft()

    def remaining_s(self, total: float | None) -> float | None:
        if not total or len(self.samples) < 2:
            return None
        (t0, d0), (t1, d1) = self.samples[0], self.samples[-1]
        if d1 <= d0 or t1 <= t0:
            return None
        return max(0.0, (total - d1) / ((d1 - d0) / (t1 - t0)))


@dataclass
class Activity:
    key: str
    label: str
    unit: str = ""
    done: float = 0.0
    total: float | None = None
    note: str = ""
    started_s: float = 0.0
    finished: bool = False
    rate: RateEstimate = field(default_factory=RateEstimate)

    def eta_s(self) -> float | None:
        return 0.0 if self.finished else self.rate.remaining_s(self.total)

    def amount(self) -> str:
        done = f"{self.done:g}" if self.done != int(self.done) else f"{int(self.done)}"
        if self.total:
            total = f"{self.total:g}" if self.total != int(self.total) else f"{int(self.total)}"
            text = f"{done}/{total}"
        else:
            text = done if self.done else ""
        return f"{text} {self.unit}".strip() if text else ""

    def line(self, now_s: float) -> str:
        """One plain line: label, amount (percent), note, elapsed, time left."""
        parts = [self.label]
        amount = self.amount()
        if amount:
            pct = f" ({100.0 * self.done / self.total:.0f}%)" if self.total else ""
            parts.append(amount + pct)
        if self.note:
            parts.append(self.note)
        tail = f"{format_duration(now_s - self.started_s)} elapsed"
        if self.finished:
            tail += ", done"
        elif self.total:
            tail += f", {format_duration(self.eta_s())} left"
        parts.append(tail)
        return "  ".join(parts)


def choose_mode(stream) -> str:
    forced = os.environ.get("MICRON_PROGRESS", "").strip().lower()
    if forced in ("live", "plain", "off"):
        return forced
    isatty = getattr(stream, "isatty", lambda: False)
    return "live" if isatty() and os.environ.get("TERM", "") != "dumb" else "plain"


class Progress:
    """`with Progress() as p: p.update(...)`; `p.print(text)` writes a line above a live display."""

    def __init__(self, stream=None, mode: str | None = None, interval_s: float | None = None,
                 clock=time.monotonic) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.mode = mode or choose_mode(self.stream)
        self.interval_s = float(interval_s if interval_s is not None
                                else os.environ.get("MICRON_PROGRESS_INTERVAL_S", PLAIN_INTERVAL_S))
        self.clock = clock
        self.activities: dict[str, Activity] = {}
        self.current: str | None = None
        self.last_plain_s = -1e18
        self._live = None
        self._bar = None
        self._tasks: dict[str, int] = {}

    # ---------------------------------------------------------------- context
    def __enter__(self) -> "Progress":
        if self.mode == "live":
            from rich.console import Console
            from rich.progress import BarColumn, Progress as RichProgress, SpinnerColumn, TextColumn, TimeElapsedColumn

            console = Console(file=self.stream)
            self._bar = RichProgress(
                SpinnerColumn(finished_text="[green]✓"), TextColumn("{task.description}"),
                BarColumn(bar_width=24), TextColumn("{task.fields[amount]}"), TextColumn("{task.fields[note]}"),
                TimeElapsedColumn(), TextColumn("[dim]{task.fields[eta]}"), console=console, refresh_per_second=8,
                transient=False)
            self._bar.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)

    def close(self, ok: bool = True) -> None:
        if ok and self.current is not None:
            self.finish(self.current)
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
            self._bar = None

    # ---------------------------------------------------------------- updates
    def update(self, key: str, label: str, done: float = 0.0, total: float | None = None, unit: str = "",
               note: str = "") -> None:
        now = self.clock()
        if key in self.activities and self.activities[key].finished:
            return      # a finished activity keeps its last figures (a late message must not reopen it)
        if key != self.current:
            if self.current is not None:
                self.finish(self.current)
            self.current = key
            act = self.activities.get(key)
            if act is None:
                act = self.activities[key] = Activity(key, label, unit, started_s=now)
            self._start(act)
        act = self.activities[key]
        changed = (done, total or None, note, label) != (act.done, act.total, act.note, act.label)
        act.label, act.unit, act.done, act.total, act.note = label, unit, float(done), (total or None), note
        act.rate.add(now, float(done))
        if self.mode == "live":
            self._render(act, now)
        elif self.mode == "plain":
            quiet_s = now - self.last_plain_s
            # a change at most every interval; no change, still a line now and then: it is alive
            if (changed and quiet_s >= self.interval_s) or quiet_s >= STILL_FACTOR * self.interval_s:
                self._plain(act, now)

    def finish(self, key: str, note: str | None = None) -> None:
        act = self.activities.get(key)
        if act is None or act.finished:
            return
        if note is not None:
            act.note = note
        act.finished = True
        now = self.clock()
        if self.mode == "live":
            self._render(act, now)
            self._bar.stop_task(self._tasks[key])
        elif self.mode == "plain":
            self._plain(act, now)
        if self.current == key:
            self.current = None

    def print(self, text: str) -> None:
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=self.stream, flush=True)

    # ---------------------------------------------------------------- output
    def _start(self, act: Activity) -> None:
        if self.mode == "live":
            self._tasks[act.key] = self._bar.add_task(act.label, total=None, amount="", note="", eta="")
        elif self.mode == "plain":
            self._plain(act, self.clock())

    def _plain(self, act: Activity, now: float) -> None:
        self.last_plain_s = now
        print(act.line(now), file=self.stream, flush=True)

    def _render(self, act: Activity, now: float) -> None:
        eta = f"eta {format_duration(act.eta_s())}" if not act.finished and act.total else ""
        total, completed = act.total, act.done
        if not total:   # an unknown amount: a pulsing bar, full once finished
            total, completed = (1.0, 1.0) if act.finished else (None, 0.0)
        self._bar.update(self._tasks[act.key], description=act.label, completed=completed, total=total,
                         amount=act.amount(), note=act.note, eta=eta)
