"""`micron bench sweep GRID.yaml`: a grid of whole sessions on Dask distributed.

Zenoh carries what happens inside a session; Dask schedules sessions. Each task runs one isolated rig
to its end (`micron session` as a child process: its own router on a free port, its own namespace,
its own monitor ports) and returns its result.json. The client writes every run as it arrives, so an
interrupted sweep goes on with `--resume`; a failed run is reported with its reason, never dropped.

GRID.yaml (every key optional but `scenarios`):

    scenarios: [clamped, handheld]
    thresholds_um: [50, 100]
    rates_hz: [1.0]                 # manual firing rates (ignored by the other scenarios)
    seeds: [1, 2, 3]                # or {start: 1, count: 10}
    variants:                       # algorithm / fidelity settings: name -> environment of the rig
      default: {}
      every2: {MICRON_LOCKSTEP_TICKS: "2"}
    session_config: configs/session-quick.yaml    # MICRON_SESSION_CONFIG for every run
    pattern: targets.json           # a targets file for every run
    timeout_s: 1800                 # wall seconds before a run is aborted

Workers: a LocalCluster of `--workers` processes (one thread each: a rig is many processes already)
by default, or an existing cluster (`--scheduler tcp://host:8786`, its workers started by
`dask scheduler` / `dask worker`) whose workers run this package and see `--out`.

Cores: `--cpus-per-worker K` pins each local worker's rigs to K cores of their own (a session's
processes inherit the pin), so two rigs never take turns on a core and a run's wall time does not
depend on what the other worker runs. Off by default: on this 2-core machine, two unpinned workers
finish a grid in 0.85x the time of two pinned ones (docs/performance.md), since a pinned rig's core
idles while its lockstep waits. On a cluster, pin `dask worker` the cluster's way (taskset, cgroups).
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

METRICS = ("mean_um", "std_um", "max_um", "time_s")
RUN_FILE = "sweep-run.json"      # what the task returned, written by the client beside the session's files


@dataclass(frozen=True)
class Task:
    scenario: str
    threshold_um: float
    rate_hz: float
    variant: str
    seed: int
    env: dict = field(default_factory=dict, compare=False, hash=False)
    out: str = ""
    pattern: str = ""
    timeout_s: float = 1800.0
    args: tuple = field(default=(), compare=False, hash=False)   # more `micron session` arguments

    @property
    def cell(self) -> str:
        setting = f"{self.threshold_um:g}um" + (f"-{self.rate_hz:g}hz" if self.scenario == "manual" else "")
        return f"{self.scenario}-{setting}-{self.variant}"

    @property
    def run_id(self) -> str:
        return f"{self.cell}-s{self.seed}"


class GridError(ValueError):
    pass


def _seeds(spec: Any) -> list[int]:
    if isinstance(spec, dict):
        return list(range(int(spec.get("start", 1)), int(spec.get("start", 1)) + int(spec["count"])))
    if isinstance(spec, list) and all(isinstance(s, int) for s in spec):
        return spec
    raise GridError(f"seeds: a list of integers or {{start, count}}, got {spec!r}")


def load_grid(path: str | Path, out: Path) -> list[Task]:
    try:
        g = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise GridError(f"{path}: {exc}") from None
    if not isinstance(g, dict) or not g.get("scenarios"):
        raise GridError(f"{path}: needs a `scenarios` list")
    unknown = set(g) - {"scenarios", "thresholds_um", "rates_hz", "seeds", "variants", "session_config", "pattern",
                        "timeout_s"}
    if unknown:
        raise GridError(f"{path}: unknown keys {sorted(unknown)}")
    base_dir = Path(path).resolve().parent
    env_all = {}
    if g.get("session_config"):
        env_all["MICRON_SESSION_CONFIG"] = str(_resolve(g["session_config"], base_dir))
    variants = g.get("variants") or {"default": {}}
    if not isinstance(variants, dict) or not all(isinstance(v, dict) for v in variants.values()):
        raise GridError(f"{path}: variants: a map of name -> environment map")
    pattern = str(_resolve(g["pattern"], base_dir)) if g.get("pattern") else ""
    tasks = []
    for scen, thr, rate, (vname, venv), seed in itertools.product(
            g["scenarios"], g.get("thresholds_um", [100.0]), g.get("rates_hz", [1.0]), variants.items(),
            _seeds(g.get("seeds", [1]))):
        if scen != "manual" and rate != g.get("rates_hz", [1.0])[0]:
            continue   # the firing rate only varies the manual scenario
        t = Task(str(scen), float(thr), float(rate), str(vname), int(seed),
                 env={**env_all, **{str(k): str(v) for k, v in venv.items()}}, pattern=pattern,
                 timeout_s=float(g.get("timeout_s", 1800.0)))
        tasks.append(Task(**{**asdict(t), "out": str(out / "runs" / t.run_id)}))
    return tasks


def _resolve(p: str, base: Path) -> Path:
    q = Path(p)
    if q.is_absolute():
        return q
    # relative to the grid file, else to the working directory (configs/... from the repository)
    return (base / q) if (base / q).exists() else q.resolve()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plan_cpus(workers: int, per_worker: int, cpus: list[int] | None = None) -> dict[str, list[int]]:
    """Local worker name -> the `per_worker` cores its rigs run on; {} (no pinning) for 0."""
    cpus = sorted(os.sched_getaffinity(0)) if cpus is None else list(cpus)
    if per_worker <= 0:
        return {}
    if per_worker * workers > len(cpus):
        raise GridError(f"{workers} workers x {per_worker} cores need {per_worker * workers}; "
                        f"this process may use {len(cpus)}")
    return {str(i): cpus[i * per_worker:(i + 1) * per_worker] for i in range(workers)}


def _pin(pins: dict[str, list[int]] | None) -> list[int] | None:
    """Pin the calling thread, and so the session it starts (a child inherits its parent thread's
    affinity), to this worker's cores."""
    if not pins:
        return None
    from dask.distributed import get_worker
    try:
        cpus = pins.get(str(get_worker().name))
    except ValueError:                     # not on a worker (called directly)
        return None
    if cpus:
        os.sched_setaffinity(0, cpus)
    return cpus


def run_task(task: Task, pins: dict[str, list[int]] | None = None) -> dict:
    """One whole session in its own rig; runs on a Dask worker. Never raises: a failure is a result."""
    t0 = time.monotonic()
    cpus = _pin(pins)
    out = Path(task.out)
    out.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, **task.env, MICRON_ZENOH_CONNECT=ep, MICRON_ZENOH_LISTEN=ep,
               MICRON_NAMESPACE=f"micron/sweep-{port}", MICRON_WEB_PORT=str(_free_port()),
               MICRON_FOXGLOVE_PORT=str(_free_port()))
    argv = [sys.executable, "-m", "orchestrator.cli", "session", "--scenario", task.scenario,
            "--threshold-um", f"{task.threshold_um:g}", "--rate-hz", f"{task.rate_hz:g}", "--seed", str(task.seed),
            "--out", str(out), "--endpoint", ep, "--quiet", "--timeout", str(task.timeout_s)]
    if task.pattern:
        argv += ["--pattern", task.pattern]
    argv += list(task.args)
    base = {"run_id": task.run_id, "cell": task.cell, "task": asdict(task), "host": socket.gethostname(),
            "pid": os.getpid(), "cpus": cpus}
    try:
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=task.timeout_s + 120,
                              stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return {**base, "status": "failed", "why": f"no end within {task.timeout_s + 120:.0f} s",
                "wall_s": time.monotonic() - t0, "result": None}
    result = None
    try:
        result = json.loads((out / "result.json").read_text())
    except (OSError, ValueError):
        pass
    ok = proc.returncode == 0 and result is not None and "summary" in result and "aborted" not in result
    why = "" if ok else ((result or {}).get("aborted") or (proc.stderr.strip().splitlines() or [""])[-1]
                         or f"exit {proc.returncode}")
    return {**base, "status": "done" if ok else "failed", "why": why, "exit": proc.returncode,
            "wall_s": time.monotonic() - t0, "result": result}


def completed(run_dir: Path) -> dict | None:
    try:
        rec = json.loads((run_dir / RUN_FILE).read_text())
    except (OSError, ValueError):
        return None
    return rec if rec.get("status") == "done" and rec.get("result") else None


def mean_ci95(values: list[float]) -> tuple[float | None, float | None, float | None]:
    """Mean and the 95 % interval of the mean (Student's t); the interval needs two values."""
    v = [x for x in values if isinstance(x, (int, float)) and math.isfinite(x)]
    if not v:
        return None, None, None
    mean = sum(v) / len(v)
    if len(v) < 2:
        return mean, None, None
    from scipy import stats
    sd = (sum((x - mean) ** 2 for x in v) / (len(v) - 1)) ** 0.5
    h = float(stats.t.ppf(0.975, len(v) - 1)) * sd / math.sqrt(len(v))
    return mean, mean - h, mean + h


def table(records: list[dict], tasks: list[Task]) -> tuple[str, list[dict]]:
    cells: dict[str, list[dict]] = {}
    for t in tasks:
        cells.setdefault(t.cell, [])
    for r in records:
        if r["status"] == "done":
            cells.setdefault(r["cell"], []).append(r)
    rows = []
    lines = ["| cell | runs | burnt | " + " | ".join(f"{k} (95 % CI)" for k in METRICS) + " |",
             "|---|---:|---:|" + "---:|" * len(METRICS)]
    for cell, runs in cells.items():
        row: dict[str, Any] = {"cell": cell, "runs": len(runs), "seeds": sorted(r["task"]["seed"] for r in runs)}
        burnt = sum(r["result"]["summary"].get("burnt", 0) for r in runs)
        planned = sum(r["result"]["summary"].get("planned", 0) for r in runs)
        row["burnt"], row["planned"] = burnt, planned
        cols = []
        for k in METRICS:
            mean, lo, hi = mean_ci95([r["result"]["summary"].get(k) for r in runs])
            row[k] = {"mean": mean, "ci95": [lo, hi]}
            cols.append("-" if mean is None else f"{mean:.1f}" + ("" if lo is None else f" [{lo:.1f}, {hi:.1f}]"))
        rows.append(row)
        lines.append(f"| {cell} | {len(runs)} | {burnt}/{planned} | " + " | ".join(cols) + " |")
    return "\n".join(lines), rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(max(4, 0.9 * len(rows) + 2), 3.5))
    xs = range(len(rows))
    means = [r["mean_um"]["mean"] if r["mean_um"]["mean"] is not None else float("nan") for r in rows]
    err = [[m - (r["mean_um"]["ci95"][0] if r["mean_um"]["ci95"][0] is not None else m) for m, r in zip(means, rows)],
           [(r["mean_um"]["ci95"][1] if r["mean_um"]["ci95"][1] is not None else m) - m for m, r in zip(means, rows)]]
    ax.bar(xs, means, yerr=err, capsize=4, color="#4a7fb5")
    ax.set_xticks(list(xs), [r["cell"] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("mean burn error (um), 95 % CI")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def _client(workers: int, scheduler: str | None):
    from dask.distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler, timeout="30s"), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def execute(tasks: list[Task], workers: int = 2, scheduler: str | None = None, resume: bool = False,
            cpus_per_worker: int = 0) -> dict[str, dict]:
    """Run the tasks on Dask (a LocalCluster of `workers`, or the cluster at `scheduler`); every run's
    record is written beside its files as it arrives. Returns run_id -> record, in no set order.
    With `cpus_per_worker`, a local worker's rigs run on cores of their own (`plan_cpus`)."""
    pins = {} if scheduler else plan_cpus(workers, cpus_per_worker)
    records: dict[str, dict] = {}
    todo = []
    for t in tasks:
        done = completed(Path(t.out)) if resume else None
        if done is not None:
            records[t.run_id] = done
        else:
            todo.append(t)
    print(f"sweep: {len(tasks)} runs in {len({t.cell for t in tasks})} cells; {len(records)} kept from before, "
          f"{len(todo)} to run on {scheduler or f'{workers} local workers'}"
          + (f" (cores {', '.join(f'{n}: {c}' for n, c in pins.items())})" if pins else ""), flush=True)
    if not todo:
        return records
    from dask.distributed import as_completed
    client, cluster = _client(workers, scheduler)
    try:
        futures = {client.submit(run_task, t, pins, key=f"micron-run-{t.run_id}-{time.time_ns()}", pure=False): t
                   for t in todo}
        for fut in as_completed(futures):
            t = futures[fut]
            try:
                rec = fut.result()
            except Exception as exc:   # the worker died or the task could not run there
                rec = {"run_id": t.run_id, "cell": t.cell, "task": asdict(t), "status": "failed",
                       "why": f"{type(exc).__name__}: {exc}", "result": None}
            records[t.run_id] = rec
            Path(t.out).mkdir(parents=True, exist_ok=True)
            (Path(t.out) / RUN_FILE).write_text(json.dumps(rec, indent=2, default=float))
            if rec.get("result") is not None and not (Path(t.out) / "result.json").exists():
                (Path(t.out) / "result.json").write_text(json.dumps(rec["result"], indent=2, default=float))
            s = (rec.get("result") or {}).get("summary", {})
            print(f"sweep: {t.run_id}: {rec['status']}"
                  + (f"  mean {s.get('mean_um', float('nan')):.1f} um  ({rec.get('wall_s', 0):.0f} s wall)"
                     if rec["status"] == "done" else f"  ({rec.get('why')})"), flush=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return records


def run_sweep(args: argparse.Namespace) -> int:
    out = Path(args.out).resolve()
    try:
        tasks = load_grid(args.grid, out)
    except GridError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        records = execute(tasks, args.workers, args.scheduler, args.resume, args.cpus_per_worker)
    except GridError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    wall = time.monotonic() - t0
    ordered = [records[t.run_id] for t in tasks if t.run_id in records]
    md, rows = table(ordered, tasks)
    failed = [{"run_id": r["run_id"], "why": r.get("why", "")} for r in ordered if r["status"] != "done"]
    summary = {"grid": str(Path(args.grid).resolve()), "runs": len(tasks), "done": len(ordered) - len(failed),
               "failed": failed, "wall_s": wall, "workers": args.scheduler or args.workers,
               "cpus_per_worker": args.cpus_per_worker, "cells": rows,
               "results": {r["run_id"]: r.get("result") for r in ordered if r["status"] == "done"}}
    (out / "sweep.json").write_text(json.dumps(summary, indent=2, default=float))
    text = f"# Sweep: {args.grid}\n\n{md}\n"
    if failed:
        text += "\nFailed runs:\n" + "\n".join(f"- {f['run_id']}: {f['why']}" for f in failed) + "\n"
    (out / "sweep.md").write_text(text)
    plot(rows, out / "sweep.png")
    print(text)
    print(f"sweep: wrote {out / 'sweep.md'}, {out / 'sweep.json'}, {out / 'sweep.png'} ({wall:.0f} s wall, "
          f"{len(failed)} failed)")
    return 0 if not failed else 1


def register(verbs) -> None:
    p = verbs.add_parser("sweep", help="a grid of sessions (scenarios x thresholds x variants x seeds) on Dask")
    p.add_argument("grid", help="the grid, YAML (see orchestrator/bench/sweep.py)")
    p.add_argument("--workers", type=int, default=2, help="local Dask worker processes (one rig each)")
    p.add_argument("--cpus-per-worker", type=int, default=0,
                   help="pin each local worker's rigs to this many cores of their own (default 0: no pinning)")
    p.add_argument("--scheduler", default=None, help="an existing Dask scheduler's address (tcp://host:8786)")
    p.add_argument("--out", default="runs/sweep")
    p.add_argument("--resume", action="store_true", help="keep the runs under --out that completed before")
    p.set_defaults(func=run_sweep)
