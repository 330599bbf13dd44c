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
    """A run's result when it completed (session.json says done, result.json validates), else None."""
    from orchestrator import report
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
    from orchestrator import paper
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
    md_photo, table_photo = table1.table1(results, source="photo_summary")
    table["image_analysis"] = table_img
    table["photograph"] = table_photo
    table["failed"] = failed
    table["trials"] = args.trials
    table["wall_s"] = time.monotonic() - t0
    (out / "table1.json").write_text(json.dumps(table, indent=2))
    table["fidelity"] = fidelity_spec(args)
    table["algorithms"] = list(algos)
    text = (f"# Table I, reproduced ({table['fidelity']} rig, {' and '.join(algos)} algorithm{'s' if len(algos) > 1 else ''}, "
            f"{args.trials} trials per setting, seeds {args.seed0}..{args.seed0 + args.trials - 1})\n\n"
            "## Errors from the true burn centres\n\n" + md + "\n\n## Errors from the post-operative image analysis "
            "(ellipse fit and k-means, as the paper scored)\n\n" + md_img + "\n\n## Errors from the post-operative "
            "photograph (the left camera's view, registered through the software's own cameras and plane, not handed "
            "over registered; burns by ellipse fit and k-means, as the paper's lab scored)\n\n" + md_photo + "\n")
    if failed:
        text += "\nFailed runs:\n" + "\n".join(f"- {f}" for f in failed) + "\n"
    (out / "table1.md").write_text(text)
    table1.fig8_png(table, out / "fig8.png")
    print(text)
    print(f"bench: wrote {out / 'table1.md'}, {out / 'table1.json'}, {out / 'fig8.png'} ({table['wall_s']:.0f} s wall)")
    return 0 if not failed else 1


def budget_numbers(result: dict, threshold_um: float) -> dict:
    """One run's figures for the budget: from truth (ASAP mm) and from the photograph at the burns'
    true centres (the paper's lab's measure without the burn detector's error), each with how many
    burns landed within the setting's threshold."""
    s = result["summary"]
    truth = [t["error_um"] for t in result.get("targets", []) if t.get("error_um") is not None]
    centres = ((result.get("photo_summary") or {}).get("true_centres") or {})
    photo = [e for e in centres.get("errors_um") or [] if e is not None]
    return {"burnt": s.get("burnt", 0), "planned": s.get("planned", 0), "time_s": s.get("time_s"),
            "truth_mean_um": s.get("mean_um"), "truth_max_um": s.get("max_um"),
            "truth_within": sum(e < threshold_um for e in truth), "truth_scored": len(truth),
            "photo_mean_um": centres.get("mean_um"), "photo_max_um": centres.get("max_um"),
            "photo_within": sum(e < threshold_um for e in photo), "photo_scored": len(photo)}


def budget_row(label: str, runs: list[dict], trials: int) -> dict:
    """A variant's figures over its seeds: the seed means' mean, sd and worst; the worst burn; the share
    of all scored burns within the threshold; the treatment time's mean and worst."""
    import statistics

    def spread(key):
        v = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
        if not v:
            return None
        return {"mean": statistics.fmean(v), "sd": statistics.stdev(v) if len(v) > 1 else 0.0, "worst": max(v)}

    def within(kind):
        n = sum(r[f"{kind}_scored"] for r in runs)
        return {"within": sum(r[f"{kind}_within"] for r in runs), "scored": n}
    return {"variant": label, "runs": len(runs), "trials": trials,
            "burnt": sum(r["burnt"] for r in runs), "planned": sum(r["planned"] for r in runs),
            "truth_mean_um": spread("truth_mean_um"), "truth_worst_burn_um": max((r["truth_max_um"] or 0.0) for r in runs) if runs else None,
            "truth": within("truth"),
            "photo_mean_um": spread("photo_mean_um"), "photo_worst_burn_um": max((r["photo_max_um"] or 0.0) for r in runs) if runs else None,
            "photo": within("photo"), "time_s": spread("time_s")}


def budget_markdown(rows: list[dict], title: str, threshold_um: float) -> str:
    def sp(v):
        return "-" if v is None else f"{v['mean']:.1f} ({v['sd']:.1f}, {v['worst']:.1f})"

    def w(v):
        return "-" if not v["scored"] else f"{v['within']}/{v['scored']} ({100.0 * v['within'] / v['scored']:.1f} %)"
    md = [f"| variant | runs | burnt | photograph at the true centres: mean µm (seed sd, worst seed) | worst burn µm "
          f"| within {threshold_um:g} µm | from truth: mean µm (seed sd, worst seed) | worst burn µm | within {threshold_um:g} µm "
          f"| time s (sd, worst) |", "|---|---|---|---|---|---|---|---|---|---|"]
    def one(v):
        return "-" if v is None else f"{v:.1f}"
    for r in rows:
        md.append(f"| {r['variant']} | {r['runs']}/{r['trials']} | {r['burnt']}/{r['planned']} | {sp(r['photo_mean_um'])} | "
                  f"{one(r['photo_worst_burn_um'])} | {w(r['photo'])} | {sp(r['truth_mean_um'])} | "
                  f"{one(r['truth_worst_burn_um'])} | {w(r['truth'])} | {sp(r['time_s'])} |")
    return f"# {title}\n\n" + "\n".join(md) + "\n"


def budget_variants(effects) -> list[tuple[str, str, list[str]]]:
    """(label, fidelity, effects off): the realistic rig, the ideal rig, then each effect off in turn."""
    return [("realistic", "realistic", []), ("ideal", "ideal", [])] + [(f"without {e}", "realistic", [e]) for e in effects]


def run_budget(args: argparse.Namespace) -> int:
    """The error budget: one setting on the realistic rig, on the ideal rig, and with each effect off in
    turn, each on the same seeds; in sequence here, or on Dask workers (`--workers`, `--scheduler`)."""
    from hardware_sim.fidelity import EFFECTS   # the effects' names only
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    variants = budget_variants(args.effects or list(EFFECTS))
    seeds = [args.seed0 + k for k in range(args.trials)]
    t0 = time.monotonic()

    def name(fidelity, without, seed):
        return f"{args.scenario}-{args.threshold_um:g}um-{'-'.join([fidelity, *without])}-{args.algorithm}-s{seed}"
    numbers: dict[tuple[str, int], dict] = {}
    failed = []
    if args.workers or args.scheduler:
        from orchestrator.bench import sweep
        env = {k: os.environ[k] for k in ("MICRON_SESSION_CONFIG",) if k in os.environ}
        tasks = {}
        for label, fidelity, without in variants:
            for seed in seeds:
                rig = ["--fidelity", fidelity] + (["--without", *without] if without else [])
                tasks[(label, seed)] = sweep.Task(args.scenario, float(args.threshold_um), float(args.rate_hz),
                                                  "-".join([fidelity, *without, args.algorithm]), seed, env=env,
                                                  out=str(out / name(fidelity, without, seed)), timeout_s=args.timeout,
                                                  args=tuple(rig + ["--algorithm", args.algorithm]))
        records = sweep.execute(list(tasks.values()), args.workers or 1, args.scheduler, args.resume)
        for key, t in tasks.items():
            rec = records.get(t.run_id, {"status": "failed", "why": "no record"})
            if rec["status"] == "done":
                numbers[key] = budget_numbers(rec["result"], args.threshold_um)
            else:
                failed.append(f"{key[0]} seed {key[1]}: {rec.get('why', '')}")
    else:
        for label, fidelity, without in variants:
            for seed in seeds:
                run = argparse.Namespace(**{**vars(args), "fidelity": fidelity, "without": without, "seed": seed,
                                            "out": str(out / name(fidelity, without, seed)), "pattern": None,
                                            "realtime": False, "quiet": True})
                done = _completed(Path(run.out)) if args.resume else None
                code, result = (0, done) if done is not None else run_session(run)
                if code == 0 and result is not None:
                    numbers[(label, seed)] = budget_numbers(result, args.threshold_um)
                else:
                    failed.append(f"{label} seed {seed}: {(result or {}).get('aborted', f'exit {code}')}")
    rows = [budget_row(label, [numbers[(label, s)] for s in seeds if (label, s) in numbers], len(seeds))
            for label, _, _ in variants]
    title = (f"Error budget: {args.scenario} {args.threshold_um:g} um, {args.algorithm} algorithm, "
             f"seeds {seeds[0]}..{seeds[-1]}")
    text = budget_markdown(rows, title, args.threshold_um)
    if failed:
        text += "\nFailed runs:\n" + "\n".join(f"- {f}" for f in failed) + "\n"
    (out / "budget.md").write_text(text)
    (out / "budget.json").write_text(json.dumps({"rows": rows, "failed": failed, "wall_s": time.monotonic() - t0}, indent=2))
    print(text)
    print(f"bench: wrote {out / 'budget.md'} ({time.monotonic() - t0:.0f} s wall)")
    return 0 if not failed else 1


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
    b.add_argument("--workers", type=int, default=0, help="run the sessions on this many local Dask workers")
    b.add_argument("--scheduler", default=None, help="run the sessions on this Dask cluster (tcp://host:8786)")
    b.set_defaults(func=run_budget, out="runs/budget")
