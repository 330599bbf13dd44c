"""Our trials beside the paper's: the row `micron session` prints, Table I over many trials, and
Fig. 8 (the table as bars)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from orchestrator.errors import ResultError
from orchestrator.paper import PAPER_BY_SETTING, PAPER_TABLE1, label, paper_row, setting_of
from orchestrator.report import validate_result
from protocol.messages.vocab import ALGORITHMS

_METRICS = ("mean_um", "std_um", "max_um", "time_s")


def format_row(result: Mapping[str, Any]) -> str:
    """The row `micron session` prints: setting, the simulated rig's fidelity, seed, burns, mean / std / max error (µm) and time (s),
    then the paper's figures for the same setting."""
    s = result.get("summary", {})
    def f(v, w=6, p=1):
        return f"{v:{w}.{p}f}" if isinstance(v, (int, float)) else f"{'-':>{w}}"
    line = (f"{result['scenario']:<9} {('%g Hz' % result['rate_hz']) if result['scenario'] == 'manual' else ('%g um' % result['threshold_um']):>7}"
            f"{('  %s rig' % result['fidelity']) if result.get('fidelity') else ''}"
            f"{('  %s algorithm' % result['algorithm']) if result.get('algorithm') else ''}  seed {result['seed']:<4} burnt {s.get('burnt', 0)}/{s.get('planned', 0)}"
            f"  mean {f(s.get('mean_um'))} um  std {f(s.get('std_um'))} um  max {f(s.get('max_um'))} um"
            f"  time {f(s.get('time_s'))} s")
    paper = paper_row(result["scenario"], result["threshold_um"], result["rate_hz"])
    if paper:
        line += f"   (paper: {paper[0]} / {paper[1]} / {paper[2]} um, {paper[3]} s)"
    return line


def algorithm_of(result: Mapping[str, Any]) -> str:
    """The pipeline a result was made with (results before the switch were micron's)."""
    return str(result.get("algorithm") or "micron")


def _aggregate(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"mean": None, "spread": None, "n": 0}
    spread = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return {"mean": float(np.mean(values)), "spread": spread, "n": len(values)}


SOURCES = ("summary", "image_summary", "photo_summary")


def table1(results: Iterable[Mapping[str, Any]], source: str = "summary") -> tuple[str, dict[str, Any]]:
    """Aggregate trials per setting: the mean over trials of each trial's mean, std, max error and
    time, with the spread (sample standard deviation across trials), beside the paper's Table I.
    `source` is "summary" (true burns), "image_summary" (image analysis of the slide as scanned) or
    "photo_summary" (the post-operative photograph registered from what it shows, as the paper's lab
    scored; its time is the treatment's).
    Every paper row is listed (ours empty where no trial ran), then settings the paper lacks. Trials
    of several algorithms (result["algorithm"]; older results are micron's) get one row each per
    setting, side by side, with the algorithm in the label."""
    if source not in SOURCES:
        raise ResultError(f"source must be one of {', '.join(SOURCES)}, got {source!r}")
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    algorithms: set[str] = set()
    for r in results:
        validate_result(r)
        algorithms.add(algorithm_of(r))
        if r.get(source) is not None:
            groups.setdefault((setting_of(r), algorithm_of(r)), []).append({"time_s": r["summary"]["time_s"], **r[source]})
    algos = [a for a in ALGORITHMS if a in algorithms] + sorted(algorithms - set(ALGORITHMS)) or ["micron"]
    settings = [row.setting for row in PAPER_TABLE1] + sorted({k for k, _ in groups if k not in PAPER_BY_SETTING})
    rows = []
    for key, algo in ((k, a) for k in settings for a in algos):
        trials = groups.get((key, algo), [])
        ours = None
        if trials:
            ours = {m: _aggregate([t[m] for t in trials if t[m] is not None]) for m in _METRICS}
        paper = PAPER_BY_SETTING.get(key)
        rows.append(
            {
                "setting": key,
                "algorithm": algo,
                "label": label(key) + (f" · {algo}" if len(algos) > 1 else ""),
                "trials": len(trials),
                "planned": sum(t["planned"] for t in trials),
                "burnt": sum(t["burnt"] for t in trials),
                "ours": ours,
                "paper": None if paper is None else {m: getattr(paper, m) for m in _METRICS},
            }
        )
    table = {"source": source, "rows": rows}

    def cell(row: dict[str, Any], m: str) -> str:
        o = row["ours"][m] if row["ours"] else None
        ours = "—" if not o or o["mean"] is None else f"{o['mean']:.1f} ± {o['spread']:.1f}"
        paper = "—" if row["paper"] is None else (f"{row['paper'][m]:.1f}" if m == "time_s" else f"{row['paper'][m]:g}")
        return f"{ours} ({paper})"

    lines = [
        "Each cell: ours as mean ± spread over the trials, the paper's figure in brackets.",
        "",
        "| setting | trials | burnt/planned | avg µm | std µm | max µm | time s |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['label']} | {row['trials']} | {row['burnt']}/{row['planned']} | "
            + " | ".join(cell(row, m) for m in _METRICS)
            + " |"
        )
    return "\n".join(lines) + "\n", table


def fig8_png(table_json: Mapping[str, Any], path: str | Path) -> Path:
    """The paper's Fig. 8: mean error per setting with std error bars, ours beside the paper's."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in table_json["rows"] if r["paper"] is not None or r["ours"] is not None]
    if not rows:
        raise ResultError("table has no rows to plot")
    x = np.arange(len(rows))
    width = 0.38

    def series(key: str) -> tuple[np.ndarray, np.ndarray]:
        mean, err = np.full(len(rows), np.nan), np.full(len(rows), np.nan)
        for i, r in enumerate(rows):
            if key == "paper" and r["paper"] is not None:
                mean[i], err[i] = r["paper"]["mean_um"], r["paper"]["std_um"]
            elif key == "ours" and r["ours"] is not None and r["ours"]["mean_um"]["mean"] is not None:
                mean[i] = r["ours"]["mean_um"]["mean"]
                err[i] = r["ours"]["std_um"]["mean"] if r["ours"]["std_um"]["mean"] is not None else 0.0
        return mean, err

    fig = Figure(figsize=(max(6.0, 1.1 * len(rows) + 2), 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for offset, key, colour, name in ((-width / 2, "ours", "tab:blue", "ours"), (width / 2, "paper", "tab:gray", "paper (Table I)")):
        mean, err = series(key)
        ok = np.isfinite(mean)
        ax.bar(x[ok] + offset, mean[ok], width, yerr=err[ok], capsize=3, color=colour, label=name)
    ax.set_xticks(x)
    ax.set_xticklabels([r["label"] for r in rows], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("average error (µm), bars: std")
    src = {"summary": "true burns", "photo_summary": "photograph"}.get(table_json.get("source"), "image analysis")
    ax.set_title(f"Average error per setting (ours: {src})")
    ax.legend()
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png")
    return p
