"""`micron bench table1`: every fixed-surface setting of the paper's Table I, trials with distinct seeds."""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from orchestrator.cli.progress import Progress
from orchestrator.cli.session import add_session_args, fidelity_spec, run_session
from orchestrator.cli.session_view import BenchView

# (scenario, threshold_um, rate_hz): the paper's Table I settings with a fixed surface
FIXED_SURFACE = (("clamped", 20, 1.0), ("clamped", 50, 1.0), ("clamped", 100, 1.0),
                 ("manual", 100, 0.5), ("manual", 100, 1.0), ("handheld", 50, 1.0), ("handheld", 100, 1.0))
PHANTOM = (("phantom", 100, 1.0),)


def _completed(run_dir: Path) -> dict | None:
    from orchestrator import paper, report
    """A run's result when it completed (session.json says done, result.json validates), else None."""
    try:
        status = json.loads((run_dir / "session.json").read_text()).get("status")
        result = json.loads((run_dir / "result.json").read_text())
    except (OSError, ValueError):
        return None
    if status != "done" or "invalid" in result:
        return None
    try:
        report.validate_result(result)
    except report.ResultError:
        return None
    return result


def algorithms_of(args: argparse.Namespace) -> tuple[str, ...]:
    """The pipelines a table runs: `--algorithm both` (its default) is micron's and the paper's."""
    from protocol.messages.vocab import ALGORITHMS
    return ALGORITHMS if args.algorithm == "both" else (args.algorithm,)


def run_dir(out: Path, scenario: str, threshold, rate, seed: int, algorithm: str) -> Path:
    """A table run's folder: micron's keep the name they had before the switch, the paper's end in -paper."""
    return out / (f"{scenario}-{threshold:g}um-{rate:g}hz-s{seed}" + ("" if algorithm == "micron" else f"-{algorithm}"))


def _on_dask(args: argparse.Namespace, settings, out: Path) -> tuple[list, list]:
    """The table's sessions as a sweep's tasks (the same runs, seeds and folders), on Dask workers."""
    from orchestrator.bench import sweep
    env = {k: os.environ[k] for k in ("MICRON_SESSION_CONFIG",) if k in os.environ}
    rig = ["--fidelity", args.fidelity] + (["--without", *args.without] if args.without else [])
    tasks = [sweep.Task(scenario, float(threshold), float(rate), algo, args.seed0 + trial, env=env,
                        out=str(run_dir(out, scenario, threshold, rate, args.seed0 + trial, algo)),
                        timeout_s=args.timeout, args=tuple(rig + ["--algorithm", algo]))
             for scenario, threshold, rate in settings for trial in range(args.trials) for algo in algorithms_of(args)]
    records = sweep.execute(tasks, args.workers or 1, args.scheduler, args.resume)
    results, failed = [], []
    for t in tasks:
        rec = records.get(t.run_id, {"status": "failed", "why": "no record"})
        if rec["status"] == "done":
            result = rec["result"]
            result["setting"] = paper.setting_of(result)
            results.append(result)
        else:
            failed.append({"scenario": t.scenario, "threshold_um": t.threshold_um, "rate_hz": t.rate_hz,
                           "seed": t.seed, "why": rec.get("why", "")})
    return results, failed


def run_table(args: argparse.Namespace) -> int:
    from orchestrator import paper, table1   # imported here: `micron` registers this verb at every start
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    settings = FIXED_SURFACE + (() if args.no_phantom else PHANTOM)
    if args.only:
        settings = tuple(s for s in settings if paper.setting_of(
            {"scenario": s[0], "threshold_um": s[1], "rate_hz": s[2]}) in args.only)
    results, failed = [], []
    t0 = time.monotonic()
    if args.workers or args.scheduler:
        results, failed = _on_dask(args, settings, out)
        settings = ()
    algos = algorithms_of(args)
    with Progress() as progress:   # runs done of planned, with the current run's phase
        view = BenchView(progress, len(settings) * args.trials * len(algos))
        # each setting and seed with every algorithm in turn: the rows side by side come from the same worlds
        for scenario, threshold, rate, trial, algo in ((*s, k, a) for s in settings for k in range(args.trials)
                                                       for a in algos):
            seed = args.seed0 + trial
            run = argparse.Namespace(**{**vars(args), "scenario": scenario, "threshold_um": threshold,
                                        "rate_hz": rate, "seed": seed, "algorithm": algo,
                                        "out": str(run_dir(out, scenario, threshold, rate, seed, algo)),
                                        "pattern": None, "realtime": False, "quiet": True, "view": view})
            view.start_run(f"{scenario} {threshold:g} um {rate:g} Hz seed {seed} {algo}")
            done = _completed(Path(run.out)) if args.resume else None
            if done is not None and (done.get("fidelity") != fidelity_spec(run)
                                     or done.get("algorithm", "micron") != algo):
                done = None   # a run on another rig, or of another algorithm, is not this table's
            if done is not None:
                view.print(f"bench: {run.out}: completed before, kept (--resume)")
                code, result = 0, done
            else:
                code, result = run_session(run)
            if code == 0 and result is not None:
                result["setting"] = paper.setting_of(result)
                results.append(result)
            else:
                failed.append({"scenario": scenario, "threshold_um": threshold, "rate_hz": rate, "seed": seed,
                               "algorithm": algo, "why": (result or {}).get("aborted", f"exit {code}")})
            view.end_run()
    md, table = table1.table1(results)
    md_img, table_img = table1.table1(results, source="image_summary")
    table["image_analysis"] = table_img
    table["failed"] = failed
    table["trials"] = args.trials
    table["wall_s"] = time.monotonic() - t0
    (out / "table1.json").write_text(json.dumps(table, indent=2))
    table["fidelity"] = fidelity_spec(args)
    table["algorithms"] = list(algos)
    text = (f"# Table I, reproduced ({table['fidelity']} rig, {' and '.join(algos)} algorithm{'s' if len(algos) > 1 else ''}, "
            f"{args.trials} trials per setting, seeds {args.seed0}..{args.seed0 + args.trials - 1})\n\n"
            "## Errors from the true burn centres\n\n" + md + "\n\n## Errors from the post-operative image analysis "
            "(ellipse fit and k-means, as the paper scored)\n\n" + md_img + "\n")
    if failed:
        text += "\nFailed runs:\n" + "\n".join(f"- {f}" for f in failed) + "\n"
    (out / "table1.md").write_text(text)
    table1.fig8_png(table, out / "fig8.png")
    print(text)
    print(f"bench: wrote {out / 'table1.md'}, {out / 'table1.json'}, {out / 'fig8.png'} ({table['wall_s']:.0f} s wall)")
    return 0 if not failed else 1


def run_budget(args: argparse.Namespace) -> int:
    """The error budget: one setting on the realistic rig, on the ideal rig, and with each effect off in turn."""
    import statistics
    from hardware_sim.fidelity import EFFECTS   # the effects' names only
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    effects = args.effects or list(EFFECTS)
    variants = [("realistic", "realistic", []), ("ideal", "ideal", [])] + [(f"without {e}", "realistic", [e]) for e in effects]
    rows = []
    t0 = time.monotonic()
    for label, fidelity, without in variants:
        runs = []
        for k in range(args.trials):
            seed = args.seed0 + k
            name = f"{args.scenario}-{args.threshold_um:g}um-{'-'.join([fidelity, *without])}-s{seed}"
            run = argparse.Namespace(**{**vars(args), "fidelity": fidelity, "without": without, "seed": seed,
                                        "out": str(out / name), "pattern": None, "realtime": False, "quiet": True})
            done = _completed(Path(run.out)) if args.resume else None
            code, result = (0, done) if done is not None else run_session(run)
            if code == 0 and result is not None:
                runs.append(result["summary"])
        def agg(key):
            vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
            return (statistics.fmean(vals), min(vals), max(vals)) if vals else None
        rows.append({"variant": label, "runs": len(runs), "mean_um": agg("mean_um"), "max_um": agg("max_um"),
                     "time_s": agg("time_s"), "burnt": [f"{r['burnt']}/{r['planned']}" for r in runs]})
    def cell(v, p=1):
        return "-" if v is None else f"{v[0]:.{p}f} ({v[1]:.{p}f}-{v[2]:.{p}f})"
    md = [f"| variant | runs | mean µm (range over seeds) | max µm | time s | burnt |", "|---|---|---|---|---|---|"]
    md += [f"| {r['variant']} | {r['runs']} | {cell(r['mean_um'])} | {cell(r['max_um'])} | {cell(r['time_s'])} | "
           f"{', '.join(r['burnt'])} |" for r in rows]
    text = (f"# Error budget: {args.scenario} {args.threshold_um:g} um, seeds {args.seed0}..{args.seed0 + args.trials - 1}\n\n"
            + "\n".join(md) + "\n")
    (out / "budget.md").write_text(text)
    (out / "budget.json").write_text(json.dumps({"rows": rows, "wall_s": time.monotonic() - t0}, indent=2))
    print(text)
    print(f"bench: wrote {out / 'budget.md'} ({time.monotonic() - t0:.0f} s wall)")
    return 0 if all(r["runs"] == args.trials for r in rows) else 1


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: table1 (the paper's Table I)")
    verbs = p.add_subparsers(dest="bench_verb", required=True)
    t = verbs.add_parser("table1", help="every fixed-surface setting of Table I, --trials each")
    # both pipelines by default: the paper's beside ours on the same seeds (the comparison)
    add_session_args(t, algorithms=("both", "micron", "paper"), default_algorithm="both")
    t.add_argument("--trials", type=int, default=3)
    t.add_argument("--seed0", type=int, default=1, help="trial k uses seed seed0 + k")
    t.add_argument("--no-phantom", action="store_true", help="leave out the eye-phantom column")
    t.add_argument("--only", nargs="*", default=None, help="setting keys, e.g. clamped_50um handheld_auto_100um")
    t.add_argument("--resume", action="store_true",
                   help="keep the runs under --out that completed before (an interrupted table goes on)")
    t.add_argument("--workers", type=int, default=0,
                   help="run the sessions on this many local Dask workers (micron bench sweep's path)")
    t.add_argument("--scheduler", default=None, help="run the sessions on this Dask cluster (tcp://host:8786)")
    t.set_defaults(func=run_table, out="runs/table1")
    # profile, latency and sweep: each module registers its own verb
    from orchestrator.bench import estimation, latency, sweep
    from orchestrator.cli import bench_profile
    for mod in (bench_profile, latency, sweep, estimation):
        mod.register(verbs)
    b = verbs.add_parser("budget", help="one setting with each effect of the realistic rig off in turn")
    add_session_args(b)
    b.add_argument("--trials", type=int, default=1)
    b.add_argument("--seed0", type=int, default=1, help="trial k uses seed seed0 + k")
    b.add_argument("--effects", nargs="*", default=None, help="effects to switch off in turn (default: all)")
    b.add_argument("--resume", action="store_true", help="keep the runs under --out that completed before")
    b.set_defaults(func=run_budget, out="runs/budget")
