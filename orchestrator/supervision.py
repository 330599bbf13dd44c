"""The session's supervision, pure (no zenoh, no clock of its own): is every service it rests on alive?

Two signals per service: its liveliness token (`alive/<name>`, which Zenoh withdraws as soon as the
process's session closes or its link to the router drops: a SIGKILL is seen in milliseconds) and its
heartbeat (a hung process keeps its token; its heartbeat stops). Plus the recorder's write errors: a
recording that cannot be written is a session that loses data.

`problem(now_s)` names the first thing wrong, or returns None; the orchestrator disarms and aborts on it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

DEVICE = "hardware_sim"
ALWAYS = (DEVICE, "vision", "controller")      # no session without them
IF_PRESENT = ("recorder",)                       # watched when alive at the start (a rig may run without)
HEARTBEAT_TIMEOUT_S = 60.0   # a hung process (its token stays); deaths are seen through liveliness at once.
#                             Lenient: on a starved 2-core machine a device's beats came 36 s apart


@dataclass
class Supervisor:
    alive: set[str] = field(default_factory=set)          # liveliness tokens present now
    beats: dict[str, float] = field(default_factory=dict)  # service -> wall time of its last heartbeat
    write_errors: int = 0                 # the recorder's own count, as last reported
    write_error: str = ""
    session_write_errors: int = 0         # failed writes into this session's recording
    out_dir: str = ""
    watched: tuple[str, ...] = ()
    lost: dict[str, str] = field(default_factory=dict)     # service -> how it was lost (first time)

    # ------------------------------------------------------------ inputs
    def token(self, service: str, present: bool) -> None:
        if present:
            self.alive.add(service)
        else:
            self.alive.discard(service)
            if service in self.watched and service not in self.lost:
                self.lost[service] = "its process or its link is gone (liveliness lost)"

    def heartbeat(self, service: str, now_s: float) -> None:
        self.beats[service] = now_s

    def recorder_status(self, stats: dict) -> None:
        """A failed write counts against this session only when it names this session's folder: a status
        that left the recorder before the session started (the last session's full disk, its failed
        close) arrives late and must not abort the next one."""
        n = stats.get("write_errors", 0)
        if not isinstance(n, int):
            return
        if n < self.write_errors:        # a restarted recorder counts from zero
            self.write_errors = 0
        if n > self.write_errors:
            self.write_errors = n
            why = str(stats.get("error", ""))
            if not self.out_dir or self.out_dir in why:
                self.session_write_errors += 1
                self.write_error = why[:300]

    # ------------------------------------------------------------ a session
    def start(self, tracking: bool, now_s: float, alive=lambda service: False, out_dir: str = "") -> list[str]:
        """Begin watching; returns the services it needs that are not alive (the session cannot start).
        `alive`: another view of presence (the node's heartbeat table); `out_dir`: the session's folder,
        which the recorder's write errors name."""
        up = lambda s: s in self.alive or self._beating(s, now_s) or alive(s)
        want = list(ALWAYS) + [s for s in IF_PRESENT if up(s)]
        if tracking:
            want.append("tracker")
        self.watched = tuple(want)
        self.lost = {}
        self.out_dir, self.session_write_errors, self.write_error = str(out_dir), 0, ""
        return [s for s in want if not up(s)]

    def track(self, tracking: bool, now_s: float) -> None:
        """The treatment tracks the eye: the tracker joins the watched set."""
        if tracking and "tracker" not in self.watched:
            self.watched = self.watched + ("tracker",)

    def stop(self) -> None:
        self.watched = ()

    def _beating(self, service: str, now_s: float) -> bool:
        return now_s - self.beats.get(service, -1e9) < HEARTBEAT_TIMEOUT_S

    def problem(self, now_s: float) -> str | None:
        for s in self.watched:
            if s in self.lost:
                return f"{s}: {self.lost[s]}"
            last = self.beats.get(s)
            if last is not None and not self._beating(s, now_s):
                return f"{s}: no heartbeat for {now_s - last:.1f} s"
        if "recorder" in self.watched and self.session_write_errors:
            return f"recorder: cannot write the recording ({self.write_error})"
        return None
