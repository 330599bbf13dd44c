"""`micron bench profile`: one session with every process measured, the budget docs/performance.md holds.

Per process: CPU seconds (user + system, from /proc, between the session's start command and its end)
per simulated second; with `--py-spy`, a sampling profile of each process (py-spy attached by pid,
`--nonblocking` so the process is never paused) summarised as the functions that hold most samples.
The device's own counters give the lockstep round trips and the wall time spent waiting for them.
Linux only (/proc); py-spy is a development tool (`pip install py-spy`), not a runtime dependency.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

from orchestrator.cli import session as session_cli

CLK_TCK = os.sysconf("SC_CLK_TCK")
POLL_S = 0.25


def _children(pid: int) -> dict[int, str]:
    """pid -> service name of this process's direct children started by the launcher."""
    out: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2:].split()[1])
            if ppid != pid:
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError):
            continue
        words = [a.decode(errors="replace") for a in argv if a]
        if "service" in words and words.index("service") + 1 < len(words):
            out[int(d.name)] = words[words.index("service") + 1]
        elif "router" in words:
            out[int(d.name)] = "router"
    return out


def cpu_s(pid: int) -> float | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    f = stat[stat.rindex(")") + 2:].split()
    return (int(f[11]) + int(f[12])) / CLK_TCK   # utime, stime (fields 14, 15)


class ProcessWatch:
    """Polls the launcher's children: their CPU, and a py-spy recorder attached to each."""

    def __init__(self, spy_dir: Path | None, rate_hz: int):
        self.spy_dir, self.rate_hz = spy_dir, rate_hz
        self.names: dict[int, str] = {}
        self.last: dict[int, float] = {}
        self.at_start: dict[int, float] = {}
        self.at_end: dict[int, float] = {}
        self.spies: list[subprocess.Popen] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        me = os.getpid()
        while not self.stop.is_set():
            for pid, name in _children(me).items():
                if pid not in self.names:
                    self.names[pid] = name
            for pid in self.names:
                c = cpu_s(pid)
                if c is not None:
                    self.last[pid] = c
            self.stop.wait(POLL_S)

    def mark_start(self) -> None:
        """The session starts: CPU is counted and py-spy attached from here (not the imports)."""
        for pid, name in list(self.names.items()):
            self.at_start[pid] = cpu_s(pid) or 0.0
            if self.spy_dir is not None:
                self.spies.append(subprocess.Popen(
                    ["py-spy", "record", "--pid", str(pid), "--nonblocking", "--rate", str(self.rate_hz),
                     "--format", "raw", "--output", str(self.spy_dir / f"{name}.txt")],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    def mark_end(self) -> None:
        for pid in self.names:
            c = cpu_s(pid)
            self.at_end[pid] = c if c is not None else self.last.get(pid, 0.0)

    def cpu_by_name(self) -> dict[str, float]:
        return {self.names[p]: self.at_end.get(p, self.last.get(p, 0.0)) - self.at_start.get(p, 0.0)
                for p in self.names}

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        for s in self.spies:
            try:
                s.wait(timeout=20)   # each ends with its process, writing its file
            except subprocess.TimeoutExpired:
                s.terminate()


def top_functions(raw: Path, n: int = 8) -> tuple[int, list[tuple[str, float, float]]]:
    """(samples, [(function, inclusive share, self share)]) from py-spy's raw (collapsed) output."""
    incl, own, total = Counter(), Counter(), 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():
            continue
        k = int(count)
        total += k
        frames = [f.split(" (")[0] + " (" + f.split(" (")[-1].split(":")[0].rsplit("/", 1)[-1] + ")"
                  if " (" in f else f for f in stack.split(";")[1:]]   # the first frame is the thread
        for f in set(frames):
            incl[f] += k
        if frames:
            own[frames[-1]] += k
    if not total:
        return 0, []
    skip = ("<module>", "Thread.", "_bootstrap", "_find_and_load", "_load_unlocked", "_call_with_frames_removed",
            "_handle_fromlist", "_LoaderBasics", "_gcd_import", "exec_module", "build_parser", "_extra_verbs", "main (cli.py)", "run_module", "_run_code", "_run_module_as_main", "serve (node.py)",
            "cmd_service (cli.py)", "<lambda>")
    rows = [(f, c / total, own[f] / total) for f, c in incl.most_common(60) if not f.startswith(skip)]
    return total, rows[:n]


def sim_seconds(mcap: Path) -> float:
    """Simulated time of a recording: ASAP poses are one per millisecond of device time."""
    from services.recorder import reading
    inf = reading.info(mcap)
    poses = [c.messages for t, c in inf.channels.items() if t.endswith("device/asap/pose")]
    return (poses[0] if poses else 0) / 1000.0


def device_stats(mcap: Path) -> dict:
    """The device's last ServiceStatus counters in the recording (ticks, lockstep waits)."""
    import protocol
    from protocol import messages as m
    from services.recorder import reading
    last: dict = {}
    for rec in reading.messages(mcap, topics=lambda t: t.endswith("hardware_sim/status"), log_time_order=False):
        try:
            last = protocol.decode(rec.data, m.ServiceStatus, rec.topic).stats
        except protocol.DecodeError:
            continue
    return last


def cmd_profile(args: argparse.Namespace) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    spy_dir = None
    if args.py_spy:
        if shutil.which("py-spy") is None:
            print("profile: py-spy is not installed (pip install py-spy)")
            return 2
        spy_dir = out / "py-spy"
        spy_dir.mkdir(exist_ok=True)
    watch = ProcessWatch(spy_dir, args.rate)
    watch.thread.start()
    base = session_cli.SessionRun

    class Measured(base):  # CPU is counted from the start command to the end of the session
        def run(self, cmd, timeout_s):
            watch.mark_start()
            self.t_start = time.monotonic()
            try:
                return super().run(cmd, timeout_s)
            finally:
                watch.mark_end()
                self.t_end = time.monotonic()

    session_cli.SessionRun = Measured
    t0 = time.monotonic()
    try:
        run = argparse.Namespace(**{**vars(args), "out": str(out / "run"), "pattern": None, "realtime": args.realtime})
        code, result = session_cli.run_session(run)
    finally:
        session_cli.SessionRun = base
        watch.close()
    wall = (result or {}).get("wall_s", time.monotonic() - t0)
    mcap = out / "run" / "session.mcap"
    sim_s = sim_seconds(mcap) if mcap.exists() else 0.0
    dev = device_stats(mcap) if mcap.exists() else {}
    cpu = watch.cpu_by_name()
    budget = {"scenario": args.scenario, "threshold_um": args.threshold_um, "seed": args.seed, "wall_s": wall,
              "sim_s": sim_s, "wall_per_sim_s": wall / sim_s if sim_s else None, "cpu_s": cpu,
              "cpu_per_sim_s": {k: v / sim_s for k, v in cpu.items()} if sim_s else {},
              "recording_bytes": mcap.stat().st_size if mcap.exists() else 0, "device": dev, "exit": code,
              "functions": {}}
    if sim_s:
        budget["recording_bytes_per_sim_s"] = budget["recording_bytes"] / sim_s
    lines = [f"session {args.scenario} {args.threshold_um:g} um seed {args.seed}: {sim_s:.1f} s simulated in "
             f"{wall:.1f} s wall ({budget['wall_per_sim_s'] or 0:.2f} wall/sim), exit {code}",
             f"{'process':<14}{'CPU s':>8}{'CPU s / sim s':>15}"]
    for k, v in sorted(cpu.items(), key=lambda kv: -kv[1]):
        lines.append(f"{k:<14}{v:8.1f}{(v / sim_s if sim_s else 0):15.3f}")
    lines.append(f"{'all':<14}{sum(cpu.values()):8.1f}{(sum(cpu.values()) / sim_s if sim_s else 0):15.3f}")
    waits, wait_s = dev.get("lockstep_waits", 0), dev.get("lockstep_wait_s", 0.0)
    if sim_s and waits:
        lines.append(f"lockstep: {waits} round trips ({waits / sim_s:.0f} per sim s), waiting {wait_s:.1f} s wall "
                     f"({wait_s / waits * 1e6:.0f} us each, {wait_s / sim_s:.2f} s wall per sim s)")
    if sim_s:
        lines.append(f"recording: {budget['recording_bytes'] / 2**20:.0f} MiB, "
                     f"{budget['recording_bytes_per_sim_s'] / 2**20:.1f} MiB per sim s")
    if spy_dir is not None:
        for f in sorted(spy_dir.glob("*.txt")):
            total, rows = top_functions(f, args.top)
            budget["functions"][f.stem] = rows
            lines.append(f"\n{f.stem} ({total} samples at {args.rate} Hz, active threads only)")
            lines += [f"  {inc * 100:5.1f} % incl  {own * 100:5.1f} % self  {fn}" for fn, inc, own in rows]
    text = "\n".join(lines)
    print(text)
    (out / "profile.txt").write_text(text + "\n")
    (out / "profile.json").write_text(json.dumps(budget, indent=2, default=float))
    print(f"profile: wrote {out / 'profile.txt'}, {out / 'profile.json'}")
    return code


def register(verbs) -> None:
    p = verbs.add_parser("profile", help="one session with each process's CPU per simulated second (and py-spy)")
    session_cli.add_session_args(p)
    p.add_argument("--py-spy", action="store_true", help="attach py-spy to every process (needs ptrace rights)")
    p.add_argument("--rate", type=int, default=50, help="py-spy samples per second")
    p.add_argument("--top", type=int, default=10, help="functions listed per process")
    p.set_defaults(func=cmd_profile, out="runs/profile", scenario="handheld")
