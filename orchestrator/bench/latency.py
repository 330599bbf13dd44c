"""`micron bench latency RUN`: the pipeline's latencies, read from a real-time recording.

Every time here is the recorder's receive clock (one process, one wall clock: `log_time`), and every
message's device stamp is its `publish_time` (the recorder writes the message's `stamp_ns` there):
- exposure: a frame's trigger on the recorder's clock is the receive of the pose of the same tick (the
  device publishes a tick's pose just before its frames), so exposure-based figures are low by that pose's
  delivery (~0.2 ms on loopback); a frame without its pose falls back on the run's clock origin (the
  smallest receive - stamp of the run's poses). So when the device falls
  behind the wall clock (a starved machine) the exposure follows it, instead of a fixed origin that
  would count the device's growing lag as the pipeline's;
- frame → vision result: the result's receive minus its frames' exposure;
- frame → goal: exposure to the first controller goal received after that vision result (the first
  goal that could use it); vision → goal the part after the result;
- pose → goal: a goal answers the pose of its stamp: receive of the goal minus receive of that pose;
- 1 kHz deadline misses: poses whose goal was received after the NEXT tick's pose (the device had
  already moved on with the old command), or never;
- the device's pace: device seconds per wall second over the run's poses (1.0 when it kept real
  time) and the worst gap between two poses' receipt.
A recording made on the accelerated (lockstep) clock has no real-time meaning: it is said so.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

import protocol
from protocol import messages as m
from services.recorder import reading

TICK_NS = 1_000_000
KEYS = ("device/asap/pose", "device/camera/left", "vision/result", "device/cmd/goal")


@dataclass
class Stat:
    n: int = 0
    p50_ms: float | None = None
    p99_ms: float | None = None
    max_ms: float | None = None

    @classmethod
    def of(cls, values_ns: list[int]) -> "Stat":
        if not values_ns:
            return cls()
        a = np.asarray(values_ns, float) / 1e6
        return cls(len(a), float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max()))


@dataclass
class Latency:
    path: str
    clock: str = "realtime"
    poses: int = 0
    frames: int = 0
    frame_to_vision: Stat = field(default_factory=Stat)
    frame_to_goal: Stat = field(default_factory=Stat)
    vision_to_goal: Stat = field(default_factory=Stat)
    pose_to_goal: Stat = field(default_factory=Stat)
    deadline_misses: int = 0
    goals_missing: int = 0
    frames_unanswered: int = 0             # frames with no vision result (dropped: vision behind in real time)
    device_pace: float | None = None       # device s per wall s over the poses (1.0: kept real time)
    worst_pose_gap_ms: float | None = None

    @property
    def miss_fraction(self) -> float:
        return self.deadline_misses / self.poses if self.poses else 0.0


def analyse(path: str | Path) -> Latency:
    out = Latency(str(path))
    suffix = {f"/{k}": k for k in KEYS}
    recs = []
    lockstep = None
    for r in reading.messages(path, topics=lambda t: t.endswith(tuple(suffix))):
        kind = next(k for s, k in suffix.items() if r.topic.endswith(s))
        recs.append((r.log_time_ns, kind, r.publish_time_ns))
        if kind == "device/asap/pose" and lockstep is None:
            try:
                lockstep = protocol.decode(r.data, m.AsapPose, r.topic).lockstep
            except protocol.DecodeError:
                pass
    if lockstep:
        out.clock = "accelerated"
    # runs: the device clock starts over at a reset; each run has its own offset to the recorder's clock
    offsets: list[int | None] = []
    last = None
    for log, kind, stamp in recs:
        if kind == "device/asap/pose":
            if not offsets or stamp < last:
                offsets.append(None)
            off = log - stamp
            offsets[-1] = off if offsets[-1] is None else min(offsets[-1], off)
            last = stamp
    run = 0
    last = None
    pose_log: dict[int, int] = {}
    next_pose_log: dict[int, int] = {}        # stamp -> receive of the next tick's pose (the deadline)
    answered: set[int] = set()
    frame_exp: dict[int, int] = {}
    pending: list[tuple[int, int]] = []       # (exposure, vision receive) waiting for the next goal
    f2v, f2g, v2g, p2g = [], [], [], []
    misses = 0
    pace_dev = pace_wall = 0
    gap_max = 0
    prev: tuple[int, int] | None = None       # (stamp, receive) of the last pose
    for log, kind, stamp in recs:
        if kind == "device/asap/pose":
            if last is not None and stamp < last:
                run += 1
                pose_log.clear()
                next_pose_log.clear()
                frame_exp.clear()
                pending.clear()
                prev = None
            if prev is not None:
                next_pose_log[prev[0]] = log
                pace_dev += stamp - prev[0]
                pace_wall += log - prev[1]
                gap_max = max(gap_max, log - prev[1])
            last = stamp
            prev = (stamp, log)
            pose_log[stamp] = log
            out.poses += 1
            continue
        if not offsets:
            continue
        off = offsets[min(run, len(offsets) - 1)]
        if kind == "device/camera/left":
            plog = pose_log.get(stamp)
            frame_exp[stamp] = plog if plog is not None else stamp + off
            out.frames += 1
        elif kind == "vision/result":
            exp = frame_exp.get(stamp)
            if exp is not None:
                f2v.append(log - exp)
                pending.append((exp, log))
        elif kind == "device/cmd/goal":
            for exp, vlog in pending:
                f2g.append(log - exp)
                v2g.append(log - vlog)
            pending.clear()
            plog = pose_log.get(stamp)
            if plog is not None and stamp not in answered:
                answered.add(stamp)
                p2g.append(log - plog)
                deadline = next_pose_log.get(stamp)
                if deadline is not None and log > deadline:
                    misses += 1
    if pace_wall > 0:
        out.device_pace = pace_dev / pace_wall
        out.worst_pose_gap_ms = gap_max / 1e6
    out.goals_missing = max(0, out.poses - len(p2g))
    out.frames_unanswered = max(0, out.frames - len(f2v))
    out.deadline_misses = misses + out.goals_missing
    out.frame_to_vision, out.frame_to_goal = Stat.of(f2v), Stat.of(f2g)
    out.vision_to_goal, out.pose_to_goal = Stat.of(v2g), Stat.of(p2g)
    return out


def format_report(r: Latency) -> str:
    def row(name: str, s: Stat) -> str:
        if not s.n:
            return f"{name:<24}{'-':>8}"
        return f"{name:<24}{s.n:8d}{s.p50_ms:10.2f}{s.p99_ms:10.2f}{s.max_ms:10.2f}"
    lines = [f"{r.path}: {r.poses} poses, {r.frames} frames ({r.clock} clock)"]
    if r.clock != "realtime":
        lines.append("  recorded on the accelerated (lockstep) clock: these wall-clock latencies say how fast the "
                     "machine ran, not what a real-time rig would see")
    lines.append(f"{'':<24}{'n':>8}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}")
    lines += [row("frame -> vision result", r.frame_to_vision), row("frame -> controller goal", r.frame_to_goal),
              row("vision result -> goal", r.vision_to_goal), row("pose -> goal", r.pose_to_goal)]
    if r.device_pace is not None:
        lines.append(f"device pace: {r.device_pace:.3f} device s per wall s (1.000 = real time); worst gap "
                     f"between two poses {r.worst_pose_gap_ms:.1f} ms")
    if r.frames:
        lines.append(f"frames with no vision result: {r.frames_unanswered} of {r.frames} "
                     f"({100 * r.frames_unanswered / r.frames:.1f} %; in real time vision drops a pair two "
                     f"periods behind)")
    lines.append(f"1 kHz deadline misses: {r.deadline_misses} of {r.poses} poses ({100 * r.miss_fraction:.2f} %; "
                 f"{r.goals_missing} never answered)")
    return "\n".join(lines)


def cmd_latency(args: argparse.Namespace) -> int:
    path = Path(args.run)
    if path.is_dir():
        path = path / "session.mcap"
    try:
        r = analyse(path)
    except (OSError, ValueError) as exc:
        print(f"latency: {path}: {exc}", file=sys.stderr)
        return 2
    if not r.poses:
        print(f"latency: {path}: no ASAP poses recorded", file=sys.stderr)
        return 2
    print(format_report(r))
    if args.json:
        Path(args.json).write_text(json.dumps({**asdict(r), "miss_fraction": r.miss_fraction}, indent=2))
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("latency", help="camera exposure -> vision -> goal, pose -> goal and 1 kHz deadline misses "
                                         "from a real-time recording")
    p.add_argument("run", help="a run folder (its session.mcap) or an MCAP file")
    p.add_argument("--json", default=None, help="also write the figures here")
    p.set_defaults(func=cmd_latency)
