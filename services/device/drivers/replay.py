"""Replay a recording as the device: the device keys of an MCAP file, in stamp order, one tick at a time.

Played keys: `device/asap/pose`, `device/camera/left|right` (paired by seq into the frame pairs the
node publishes together) and `device/laser/event`. The driver's clock is the recording's device clock:
it starts at the first recorded stamp and each `read(period_ns)` returns what was stamped in
[clock, clock + period) and moves the clock on by the period, so the device node paces a replay like
the simulator (realtime or accelerated/lockstep). Commands are accepted and ignored: goals cannot move
a recording and a replay never fires (the servo and laser report off); they are counted in `detail`.

Configuration: `{"path": FILE}`, else env `MICRON_REPLAY_FILE`; optional `namespace` (default: the
one the recorder wrote in the file, else any namespace whose device keys are found). A file cut short
(no footer) plays up to its last whole chunk. `reset` (sim/cmd/reset) rewinds to the start.

A recording spanning a simulator reset holds two device clocks; a stamp more than RESTART_NS behind
the newest one starts a new segment, played after the current one with the clock set back to it.
"""
from __future__ import annotations

import heapq
import itertools
import logging
import os
from collections import Counter
from pathlib import Path
from typing import Any, Iterator

import protocol
from protocol import messages as m
from services.device.driver import Commands, Driver, Readings, Result
from services.recorder import reading

log = logging.getLogger("micron.device.replay")

DEVICE_KEYS: dict[str, type[protocol.Message]] = {
    "device/asap/pose": m.AsapPose,
    "device/camera/left": m.CameraFrame,
    "device/camera/right": m.CameraFrame,
    "device/laser/event": m.LaserEvent,
}
REORDER_NS = 200_000_000     # keys reach the recorder out of stamp order by far less than this
RESTART_NS = 1_000_000_000   # a stamp this far behind the newest is a restarted device clock


class ReplayDriver(Driver):
    name = "replay"
    steppable = True

    def __init__(self) -> None:
        super().__init__()
        self.path: Path | None = None
        self.ns = ""
        self._clock_ns = 0
        self._records: Iterator[reading.Record] | None = None
        self._heap: list[tuple[int, int, str, Any]] = []
        self._order = itertools.count()
        self._pending: dict[int, dict[str, m.CameraFrame]] = {}   # seq -> the half of a pair seen so far
        self._held: tuple[int, str, Any] | None = None            # first item of the next clock segment
        self._max_seen: int | None = None
        self._eof = False
        self.played: Counter = Counter()
        self.ignored: Counter = Counter()
        self.rejected: Counter = Counter()
        self.segments = 1

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, config: dict[str, Any]) -> Result:
        path = config.get("path") or os.environ.get("MICRON_REPLAY_FILE", "")
        if not path:
            self.detail = "replay: no recording given (config 'path' or env MICRON_REPLAY_FILE)"
            return Result.ERROR
        p = Path(path)
        if not p.is_file():
            self.detail = f"replay: no such file {p}"
            return Result.ERROR
        self.path = p
        recorded_ns = reading.head_metadata(p).get("micron", {}).get("namespace", "")
        self.ns = (config.get("namespace") or recorded_ns).strip("/")
        self.scenario = f"replay:{p.name}"
        self.seed = int(config.get("seed", 0) or 0)
        self._rewind()
        if self._max_seen is None and self._held is None:
            self.detail = f"replay: no device keys in {p}"
            return Result.ERROR
        self.detail = f"replay: {p}"
        return Result.OK

    def on_finalize(self) -> None:
        self._close_records()

    def reset(self, scenario: str, seed: int, fidelity: str = "ideal") -> Result:
        """A replay cannot rebuild a world; it starts its recording over."""
        if self.path is None:
            return self._fail("replay: not configured")
        self._rewind()
        self.detail = f"replay: rewound {self.path.name}"
        return Result.OK

    # ------------------------------------------------------------ the recording
    def _rel(self, topic: str) -> str | None:
        if self.ns:
            prefix = self.ns + "/"
            rel = topic[len(prefix):] if topic.startswith(prefix) else None
            return rel if rel in DEVICE_KEYS else None
        for rel in DEVICE_KEYS:  # namespace unknown: the key's tail names it
            if topic == rel or topic.endswith("/" + rel):
                return rel
        return None

    def _close_records(self) -> None:
        if self._records is not None:
            self._records.close()  # a generator: closes the file it holds
            self._records = None

    def _rewind(self) -> None:
        self._close_records()
        self._records = reading.messages(self.path, topics=lambda t: self._rel(t) is not None)
        self._heap, self._pending, self._held = [], {}, None
        self._max_seen, self._eof, self.segments = None, False, 1
        self.played.clear()
        self._fill(None)  # the first item sets the clock
        self._clock_ns = self._max_seen if self._max_seen is not None else 0

    def _decode(self, rec: reading.Record) -> tuple[int, str, Any] | None:
        rel = self._rel(rec.topic)
        try:
            msg = protocol.decode(rec.data, DEVICE_KEYS[rel], rec.topic)
        except protocol.DecodeError as exc:
            self.rejected[rel] += 1
            if self.rejected[rel] <= 5:
                log.warning("replay: skipping a recorded message: %s", exc)
            return None
        return msg.stamp_ns, rel, msg

    def _push(self, item: tuple[int, str, Any]) -> None:
        stamp, rel, msg = item
        if rel.startswith("device/camera/"):
            half = self._pending.setdefault(msg.seq, {})
            half[msg.camera] = msg
            if len(half) < 2:
                return
            del self._pending[msg.seq]
            heapq.heappush(self._heap, (half["left"].stamp_ns, next(self._order), "frames",
                                        (half["left"], half["right"])))
        else:
            heapq.heappush(self._heap, (stamp, next(self._order), rel, msg))

    def _fill(self, horizon_ns: int | None) -> None:
        """Read on until the newest stamp passes the horizon (None: until one item is queued)."""
        while not self._eof and self._held is None:
            if horizon_ns is None and (self._heap or self._pending):
                return
            if horizon_ns is not None and self._max_seen is not None and self._max_seen >= horizon_ns:
                return
            try:
                rec = next(self._records)
            except StopIteration:
                self._eof = True
                return
            item = self._decode(rec)
            if item is None:
                continue
            if self._max_seen is not None and item[0] < self._max_seen - RESTART_NS:
                self._held = item
                return
            self._max_seen = item[0] if self._max_seen is None else max(self._max_seen, item[0])
            self._push(item)

    # ------------------------------------------------------------ the tick
    def read(self, period_ns: int) -> Readings:
        self.require_active()
        end = self._clock_ns + int(period_ns)
        self._fill(end + REORDER_NS)
        out = Readings()
        while self._heap and self._heap[0][0] < end:
            _, _, kind, msg = heapq.heappop(self._heap)
            if kind == "frames":
                out.frames.append(msg)
            elif kind == "device/asap/pose":
                out.poses.append(msg)
            else:
                out.laser_events.append(msg)
            self.played[kind] += 1
        stale = [seq for seq, half in self._pending.items()
                 if next(iter(half.values())).stamp_ns < end - REORDER_NS]
        for seq in stale:  # its partner never came: a pair is published whole or not at all
            del self._pending[seq]
            self.rejected["unpaired_frame"] += 1
        if not self._heap and self._held is not None:
            # this segment is played out: the next one starts at its own (earlier) stamps
            self._clock_ns, self._max_seen = self._held[0], self._held[0]
            self.rejected["unpaired_frame"] += len(self._pending)
            self._pending.clear()
            item, self._held = self._held, None
            self._push(item)
            self.segments += 1
            log.info("replay: device clock restarts at %d ns (segment %d)", self._clock_ns, self.segments)
        else:
            self._clock_ns = end
        return out

    def write(self, commands: Commands) -> Result:
        self.require_active()
        if commands.goal is not None:
            self.ignored["goal"] += 1
        if commands.enable is not None:
            self.ignored["enable"] += 1
        if commands.operator is not None:
            self.ignored["operator"] += 1
        self.ignored["fire"] += len(commands.fire)
        return Result.OK

    @property
    def stamp_ns(self) -> int:
        return self._clock_ns

    @property
    def finished(self) -> bool:
        return self._eof and not self._heap and self._held is None

    def status(self, clock: str) -> m.DeviceStatus:
        if self.path is not None:
            played = ", ".join(f"{k.split('/')[-1]} {n}" for k, n in sorted(self.played.items())) or "nothing yet"
            ignored = sum(self.ignored.values())
            self.detail = (f"replay {self.path.name}: {'end of recording; ' if self.finished else ''}"
                           f"played {played}; {ignored} commands ignored")
        return super().status(clock)
