"""`micron runs`: the run folders a session leaves (list, show, clean, replay into the web monitor).

A run folder is what `micron session` writes (result.json, session.json, session.mcap, logs/); a
folder of run folders (`micron bench table1`'s) is listed as one entry with its runs counted.
`MICRON_RUNS_DIR` is where runs live (default `runs/`); a session warns when that folder passes
`MICRON_RUNS_WARN_GB` (default 4 GB; a full-length session's recording is ~0.8 GB).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

RUN_FILES = ("result.json", "session.json", "session.mcap", "logs")
NAME_TIME = re.compile(r"^(\d{8}-\d{6})-")
DEFAULT_WARN_GB = 4.0


def runs_dir() -> Path:
    return Path(os.environ.get("MICRON_RUNS_DIR", "runs"))


def warn_bytes() -> float:
    try:
        return float(os.environ.get("MICRON_RUNS_WARN_GB", DEFAULT_WARN_GB)) * 1e9
    except ValueError:
        return DEFAULT_WARN_GB * 1e9


def human_size(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} GB"


def folder_size(path: Path) -> int:
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def is_run(path: Path) -> bool:
    return path.is_dir() and any((path / f).exists() for f in RUN_FILES)


@dataclass
class Run:
    path: Path
    when: datetime
    size: int
    result: dict | None
    status: str          # done, aborted, incomplete (no session.json: stopped or still running)
    runs: int = 1        # > 1 for a folder of runs (a bench)

    @property
    def name(self) -> str:
        return self.path.name


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _when(path: Path) -> datetime:
    m = NAME_TIME.match(path.name)
    if m:
        try:
            return datetime.strptime(m.group(1), "%Y%m%d-%H%M%S")
        except ValueError:
            pass
    return datetime.fromtimestamp(path.stat().st_mtime)


def load_run(path: Path) -> Run:
    if not is_run(path):
        inner = [p for p in path.iterdir() if is_run(p)] if path.is_dir() else []
        return Run(path, _when(path), folder_size(path), None, "group" if inner else "other", runs=len(inner))
    session = _read_json(path / "session.json") or {}
    result = _read_json(path / "result.json")
    status = session.get("status") or ("incomplete" if result is None else result.get("status", "incomplete"))
    return Run(path, _when(path), folder_size(path), result, status)


def list_runs(root: Path | None = None) -> list[Run]:
    """Every entry of the runs folder, oldest first."""
    root = root or runs_dir()
    if not root.is_dir():
        return []
    return sorted((load_run(p) for p in root.iterdir() if p.is_dir()), key=lambda r: r.when)


def row_text(run: Run) -> str:
    r = run.result or {}
    if run.status == "group":
        return f"{run.runs} runs"
    if run.status == "other":
        return "(not a run folder)"
    s = r.get("summary") or {}
    if run.status == "done" and s.get("planned"):
        mean = s.get("mean_um")
        return (f"burnt {s.get('burnt', 0)}/{s.get('planned')}"
                + (f"  mean {mean:.1f} um" if isinstance(mean, (int, float)) else "")
                + (f"  time {s['time_s']:.1f} s" if isinstance(s.get("time_s"), (int, float)) else ""))
    if run.status == "done":
        return "calibration only"
    if run.status == "aborted":
        return "aborted: " + str(r.get("aborted", ""))[:60]
    return "incomplete (stopped early, or running)"


def setting_text(run: Run) -> tuple[str, str]:
    r = run.result or {}
    scen = r.get("scenario", "")
    seed = str(r.get("seed", ""))
    if not scen:   # no result yet: the folder's name carries them
        m = re.match(r"^\d{8}-\d{6}-(\w+)-s(\d+)$", run.name)
        if m:
            scen, seed = m.group(1), m.group(2)
    return scen or "-", seed or "-"


def resolve(spec: str, root: Path | None = None) -> Path:
    """A run named by its path, its folder name, a unique part of the name, or `last`."""
    root = root or runs_dir()
    p = Path(spec)
    if p.is_dir():
        return p
    if spec in ("last", "latest"):
        runs = [r for r in list_runs(root) if r.status != "other"]
        if runs:
            return runs[-1].path
        raise LookupError(f"no runs in {root}")
    if (root / spec).is_dir():
        return root / spec
    hits = [r.path for r in list_runs(root) if spec in r.name]
    if len(hits) == 1:
        return hits[0]
    if hits:
        raise LookupError(f"{spec!r} names {len(hits)} runs in {root}: " + ", ".join(h.name for h in hits[:5]))
    raise LookupError(f"no run {spec!r} in {root} (`micron runs` lists them)")


def replay_command(run_path: Path) -> str:
    return f"micron runs replay {run_path}"


# ---------------------------------------------------------------- verbs
def cmd_list(args: argparse.Namespace) -> int:
    root = Path(args.dir)
    runs = list_runs(root)
    if not runs:
        print(f"runs: none in {root}")
        return 0
    print(f"{'time':<19}  {'scenario':<9} {'seed':>4}  {'size':>9}  {'run':<34} row")
    for r in runs:
        scen, seed = setting_text(r)
        print(f"{r.when:%Y-%m-%d %H:%M:%S}  {scen:<9} {seed:>4}  {human_size(r.size):>9}  {r.name:<34} {row_text(r)}")
    total = sum(r.size for r in runs)
    print(f"runs: {len(runs)} in {root}, {human_size(total)}"
          + (f" (over the {human_size(warn_bytes())} warning: `micron runs clean --keep 5`)"
             if total > warn_bytes() else ""))
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from orchestrator.table1 import format_row

    try:
        path = resolve(args.run, Path(args.dir))
    except LookupError as exc:
        print(f"runs: {exc}", file=sys.stderr)
        return 2
    run = load_run(path)
    print(f"run       {path}  ({run.when:%Y-%m-%d %H:%M:%S}, {human_size(run.size)}, {run.status})")
    r = run.result
    if r and run.status == "done" and (r.get("summary") or {}).get("planned"):
        print(f"row       {format_row(r)}")
    else:
        print(f"row       {row_text(run)}")
    pictures = sorted(p.resolve() for p in path.glob("*.png"))
    if r and r.get("postop_png") and Path(r["postop_png"]).resolve() not in pictures:
        pictures.insert(0, Path(r["postop_png"]).resolve())
    for i, pic in enumerate(pictures):
        print(f"{'pictures' if i == 0 else '':<9} {pic}")
    mcap = path / "session.mcap"
    if mcap.exists():
        print(f"recording {mcap} ({human_size(mcap.stat().st_size)})")
        print(f"  web monitor   {replay_command(path)}   (then open the address it prints)")
        print(f"  Foxglove      micron export --foxglove {mcap} {path / 'foxglove.mcap'}   (then open that file)")
        print(f"  its keys      micron inspect {mcap}")
    if (path / "logs").is_dir():
        print(f"logs      {path / 'logs'}")
    return 0


def parse_age(text: str) -> float:
    """'7d', '12h', '30m', '90s' or a bare number of days, in seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhdw]?)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"not an age: {text!r} (use e.g. 7d, 12h, 30m)")
    return float(m.group(1)) * {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800, "": 86400}[m.group(2)]


def cmd_clean(args: argparse.Namespace) -> int:
    root = Path(args.dir)
    if args.keep is None and args.older_than is None:
        print("runs clean: say what to remove: --keep N (keep the newest N) and/or --older-than AGE (e.g. 7d)",
              file=sys.stderr)
        return 2
    runs = [r for r in list_runs(root) if r.status != "other"]
    doomed = runs[:-args.keep] if args.keep else list(runs) if args.keep == 0 else []
    if args.older_than is not None:
        cutoff = datetime.fromtimestamp(time.time() - args.older_than)
        old = [r for r in runs if r.when < cutoff]
        doomed = old if args.keep is None else [r for r in doomed if r in old]
    freed = 0
    for r in doomed:
        if args.dry_run:
            print(f"runs clean: would remove {r.path} ({human_size(r.size)})")
        else:
            shutil.rmtree(r.path, ignore_errors=True)
        freed += r.size
    left = len(runs) - len(doomed)
    verb = "would free" if args.dry_run else "freed"
    print(f"runs clean: {'would remove' if args.dry_run else 'removed'} {len(doomed)} of {len(runs)} runs, "
          f"{verb} {human_size(freed)}; {left} left in {root}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """A router and the web monitor, then the run's recording played into it; Ctrl-C stops all."""
    import signal
    import threading

    from orchestrator.cli.launcher import Launcher
    from orchestrator.cli.watch import wait_for_services

    try:
        path = resolve(args.run, Path(args.dir))
    except LookupError as exc:
        print(f"runs: {exc}", file=sys.stderr)
        return 2
    mcap = path / "session.mcap"
    if not mcap.exists():
        print(f"runs: {path} has no recording (session.mcap)", file=sys.stderr)
        return 2
    endpoint = args.endpoint
    from orchestrator.cli.launcher import endpoint_port
    from orchestrator.preflight import port_in_use
    host, port = endpoint_port(endpoint)
    if port_in_use(host, port):
        # a recording played into a live rig would mix its poses and frames with the rig's own
        print(f"runs replay: something already listens on {endpoint} (a running rig?); replay on a free port: "
              f"MICRON_ZENOH_CONNECT=tcp/{host}:PORT MICRON_ZENOH_LISTEN=tcp/{host}:PORT micron runs replay ...",
              file=sys.stderr)
        return 2
    import tempfile
    logs = Path(tempfile.mkdtemp(prefix="micron-replay-"))
    launcher = Launcher(endpoint=endpoint, only=["web"], log_dir=logs)
    print(f"runs replay: starting a router and the web monitor (logs in {logs})", flush=True)
    try:
        launcher.start(timeout_s=45.0)
    except RuntimeError as exc:
        print(f"runs replay: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    try:
        if "web" not in wait_for_services(["web"], endpoint, timeout_s=120):
            print(f"runs replay: the web monitor sent no heartbeat in 120 s (its log: {logs / 'web.log'})",
                  file=sys.stderr)
            return 2
        port = os.environ.get("MICRON_WEB_PORT", "8080")
        print(f"runs replay: open http://127.0.0.1:{port} ; playing {mcap} at rate {args.rate:g}; Ctrl-C stops",
              flush=True)
        from services.recorder import verbs as rec
        code = rec.cmd_replay(argparse.Namespace(file=str(mcap), rate=args.rate, keys=None, start_offset=0.0,
                                                 loop=args.loop, ns=None, commands=False, endpoint=endpoint,
                                                 quiet=False))
        if code == 0 and not args.exit:
            print("runs replay: finished; the page keeps the last state until Ctrl-C", flush=True)
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
            signal.signal(signal.SIGINT, lambda *_: stop.set())
            stop.wait()
        return code
    finally:
        launcher.stop()


def after_session(out: Path, result: dict | None) -> None:
    """What a person needs after a session: where it is, its picture, how to watch it again; and a
    warning when the runs folder has grown past the limit."""
    out = Path(out)
    postop = (result or {}).get("postop_png") or (str(out / "postop.png") if (out / "postop.png").exists() else "")
    print(f"run folder:  {out}")
    if postop:
        print(f"post-op:     {postop}")
    if (out / "session.mcap").exists():
        print(f"replay:      {replay_command(out)}")
    root = out.parent
    total = folder_size(root)
    if total > warn_bytes():
        n = sum(1 for p in root.iterdir() if p.is_dir())
        print(f"warning: {root} holds {human_size(total)} in {n} runs (over MICRON_RUNS_WARN_GB="
              f"{warn_bytes() / 1e9:g}); `micron runs` lists them, `micron runs clean --keep 5` frees space",
              file=sys.stderr)


def register(sub) -> None:
    p = sub.add_parser("runs", help="list the run folders; show, clean or replay one")
    p.add_argument("--dir", default=str(runs_dir()), help="the runs folder (default MICRON_RUNS_DIR or runs/)")
    p.set_defaults(func=cmd_list)
    verbs = p.add_subparsers(dest="runs_verb")
    here = argparse.ArgumentParser(add_help=False)   # --dir after the sub-verb too
    here.add_argument("--dir", default=argparse.SUPPRESS, help="the runs folder")
    s = verbs.add_parser("show", parents=[here], help="a run's row, its pictures, and how to open its recording")
    s.add_argument("run", help="a run folder, its name, part of its name, or 'last'")
    s.set_defaults(func=cmd_show)
    c = verbs.add_parser("clean", parents=[here], help="remove old runs and say how much that freed")
    c.add_argument("--keep", type=int, default=None, metavar="N", help="keep the newest N runs")
    c.add_argument("--older-than", type=parse_age, default=None, metavar="AGE",
                   help="remove runs older than AGE (7d, 12h, 30m; a bare number is days)")
    c.add_argument("--dry-run", action="store_true", help="say what would go, remove nothing")
    c.set_defaults(func=cmd_clean)
    r = verbs.add_parser("replay", parents=[here], help="start the web monitor and play a run's recording into it")
    r.add_argument("run", nargs="?", default="last", help="a run (default: the newest)")
    r.add_argument("--rate", type=float, default=1.0, help="playback speed")
    r.add_argument("--loop", action="store_true")
    r.add_argument("--exit", action="store_true", help="stop when the recording ends")
    r.add_argument("--endpoint", default=os.environ.get("MICRON_ZENOH_CONNECT", "tcp/127.0.0.1:7447"))
    r.set_defaults(func=cmd_replay)
