"""result.json (builder, validator, file I/O) and the paper's Table I / Fig. 8 beside ours.

A result is one trial: one session treating one pattern. Its shape (schema "micron.result" v1):

    scenario: str, setting: str (Table I key, see `setting_of`), seed: int,
    threshold_um: number | null (automated trials), rate_hz: number | null (manual trials),
    summary:       {planned, burnt, mean_um, std_um, max_um, time_s}   errors from the true burns
    image_summary: the same from the post-operative image analysis, or null if none was made
    targets: [{id, target_mm, target_uv_mm, burn_mm, burn_uv_mm, error_um, image_error_um}]
             (burn_* and error_um null for a target not burnt; image_error_um null if not found)
    refusals: {reason: count}   (how often firing was refused, by reason)
    versions: {name: version}
    ... any further keys the session adds (they are kept, not checked).

Errors are in µm, positions in mm (ASAP for *_mm, surface (u, v) for *_uv_mm), times in s; NaN
never appears (JSON has none): a missing value is null.
"""

from __future__ import annotations

import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from orchestrator.errors import ResultError
from protocol import messages as m
from protocol.summary import summarize

SCHEMA = "micron.result"
SCHEMA_VERSION = 1
_METRICS = ("mean_um", "std_um", "max_um", "time_s")


# --- the paper's Table I ------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperRow:
    setting: str
    kind: str  # clamped | handheld | phantom
    label: str
    mean_um: float
    std_um: float
    max_um: float
    time_s: float


# FIGURES.md, from the paper's Table I (32 targets per trial, three trials averaged).
PAPER_TABLE1: tuple[PaperRow, ...] = (
    PaperRow("clamped_20um", "clamped", "clamped, 20 µm", 26, 11, 69, 31.9),
    PaperRow("clamped_50um", "clamped", "clamped, 50 µm", 26, 13, 73, 24.2),
    PaperRow("clamped_100um", "clamped", "clamped, 100 µm", 30, 14, 103, 21.4),
    PaperRow("handheld_manual_0.5hz", "handheld", "handheld manual, 0.5 Hz", 102, 57, 250, 64.0),
    PaperRow("handheld_manual_1.0hz", "handheld", "handheld manual, 1.0 Hz", 104, 55, 265, 32.0),
    PaperRow("handheld_auto_50um", "handheld", "handheld automated, 50 µm", 36, 19, 109, 44.0),
    PaperRow("handheld_auto_100um", "handheld", "handheld automated, 100 µm", 38, 19, 96, 22.9),
    PaperRow("phantom_auto_100um", "phantom", "eye phantom, automated, 100 µm", 65, 32, 175, 23.9),
)
PAPER_BY_SETTING = {r.setting: r for r in PAPER_TABLE1}


def setting_of(result: Mapping[str, Any]) -> str:
    """The Table I key of a result: its `setting` if given, else from `scenario` (clamped | handheld
    | phantom/eye, and "manual" in it or a rate without a threshold for manual trials) and the
    threshold (`_50um`) or rate (`_1.0hz`). Keys not in the paper are still returned (e.g.
    "clamped_30um"); they just have no paper values."""
    if result.get("setting"):
        return str(result["setting"])
    scen = str(result.get("scenario", "")).lower()
    thr, rate = result.get("threshold_um"), result.get("rate_hz")
    if "phantom" in scen or "eye" in scen:
        kind = "phantom"
    elif "clamp" in scen:
        kind = "clamped"
    elif "hand" in scen or "manual" in scen:
        kind = "handheld"
    else:
        kind = scen.replace(" ", "_") or "unknown"
    manual = "manual" in scen or (thr is None and rate is not None)
    if manual:
        value = f"{float(rate):.1f}hz" if rate is not None else "unknown_rate"
    else:
        value = f"{float(thr):g}um" if thr is not None else "unknown_threshold"
    mode = "_manual" if manual else ("" if kind == "clamped" else "_auto")
    return f"{kind}{mode}_{value}"


def _label(setting: str) -> str:
    row = PAPER_BY_SETTING.get(setting)
    return row.label if row else setting.replace("_", " ")


# --- building and checking a result -------------------------------------------------------------


def default_versions() -> dict[str, str]:
    import cv2
    import scipy

    import orchestrator

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "scipy": scipy.__version__,
        "orchestrator": orchestrator.__version__,
    }


def _num(x: Any) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _rows(a: Any, cols: int, n: int, what: str) -> np.ndarray:
    arr = np.full((n, cols), np.nan) if a is None else np.asarray(a, dtype=float)
    if arr.shape != (n, cols):
        raise ResultError(f"{what} must have shape ({n}, {cols}) (NaN rows for unburnt), got {arr.shape}")
    return arr


def _point(row: np.ndarray) -> list[float] | None:
    return None if not np.all(np.isfinite(row)) else [float(v) for v in row]


def _errors(a: Any, n: int, what: str) -> np.ndarray:
    if a is None:
        return np.full(n, np.nan)
    e = np.array([np.nan if v is None else float(v) for v in a], dtype=float)
    if e.shape != (n,):
        raise ResultError(f"{what} must have one entry per target ({n}, None or NaN when none), got {e.shape}")
    return e


def build_result(
    *,
    scenario: str,
    seed: int,
    threshold_um: float | None,
    rate_hz: float | None,
    targets_mm: Sequence[Sequence[float]] | np.ndarray,
    targets_uv_mm: Sequence[Sequence[float]] | np.ndarray,
    burns_mm: Sequence[Sequence[float]] | np.ndarray | None,
    burns_uv_mm: Sequence[Sequence[float]] | np.ndarray | None,
    errors_um: Sequence[float | None] | np.ndarray | None,
    time_s: float,
    image_errors_um: Sequence[float | None] | np.ndarray | None = None,
    refusals: Mapping[str, int] | None = None,
    versions: Mapping[str, str] | None = None,
    setting: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """One trial's result.json dict. Rows are per target (row i is target i; a NaN row or a None
    error for a target that was not burnt, or whose burn the image did not show). The errors are the
    scorer's (the scoring service's, from truth and from the post-operative image); the summaries
    are computed here from them. `image_errors_um` None: no image was scored (image_summary null).
    The result is validated before return."""
    uv = np.asarray(targets_uv_mm, dtype=float)
    n = len(uv)
    t_mm = _rows(targets_mm, 3, n, "targets_mm")
    b_mm = _rows(burns_mm, 3, n, "burns_mm")
    b_uv = _rows(burns_uv_mm, 2, n, "burns_uv_mm")
    err = _errors(errors_um, n, "errors_um")
    image_err = _errors(image_errors_um, n, "image_errors_um")
    image_summary = None
    if image_errors_um is not None:
        image_summary = {**summarize(image_err).as_dict(), "time_s": float(time_s)}
    targets = [
        {
            "id": i,
            "target_mm": _point(t_mm[i]),
            "target_uv_mm": _point(uv[i]),
            "burn_mm": _point(b_mm[i]),
            "burn_uv_mm": _point(b_uv[i]),
            "error_um": _num(err[i]),
            "image_error_um": _num(image_err[i]),
        }
        for i in range(n)
    ]
    result: dict[str, Any] = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "scenario": scenario,
        "seed": int(seed),
        "threshold_um": _num(threshold_um),
        "rate_hz": _num(rate_hz),
        "summary": {**summarize(err).as_dict(), "time_s": float(time_s)},
        "image_summary": image_summary,
        "targets": targets,
        "refusals": {str(k): int(v) for k, v in (refusals or {}).items()},
        "versions": {**default_versions(), **{str(k): str(v) for k, v in (versions or {}).items()}},
    }
    result["setting"] = setting or setting_of(result)
    for k, v in (extra or {}).items():
        if k in result:
            raise ResultError(f"extra key {k!r} would overwrite a result field")
        result[k] = v
    validate_result(result)
    return result


def result_from_session(report: Mapping[str, Any], plan: m.Plan, score: m.Score | None) -> dict[str, Any]:
    """result.json of a finished session: its plan, its treatment (report["treat"]) and, if a scoring
    service scored it, the score. Without a score no burn has a measured error: `summary.burnt` is
    then 0 and `treat.burns` says how many shots the device fired."""
    treat = report["treat"]
    n = len(plan.targets)
    burns_mm, burns_uv, errors, image_errors = np.full((n, 3), np.nan), np.full((n, 2), np.nan), [None] * n, None
    if score is not None:
        by_id = {t.target_id: t for t in score.targets}
        image_errors = [None] * n if score.image_summary else None
        for i, t in enumerate(plan.targets):
            ts = by_id.get(t.target_id)
            if ts is None:
                continue
            if ts.burnt:
                burns_mm[i], burns_uv[i], errors[i] = ts.burn_mm, ts.burn_uv_mm, ts.error_um
            if image_errors is not None and ts.image_error_um >= 0:
                image_errors[i] = ts.image_error_um
    extra = {k: v for k, v in report.items() if k not in ("scenario", "seed", "threshold_um", "rate_hz", "versions")}
    if score is not None:
        extra["postop_png"] = score.postop_png
    result = build_result(
        scenario=report["scenario"], seed=report["seed"], threshold_um=report["threshold_um"] or None,
        rate_hz=report["rate_hz"] or None, targets_mm=[t.p_mm for t in plan.targets],
        targets_uv_mm=[t.uv_mm for t in plan.targets], burns_mm=burns_mm, burns_uv_mm=burns_uv, errors_um=errors,
        time_s=treat["time_s"], image_errors_um=image_errors, refusals=treat["refusals"],
        versions=report.get("versions"), extra=extra)
    return result


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_summary(s: Any, where: str) -> None:
    if not isinstance(s, Mapping):
        raise ResultError(f"{where} must be an object, got {type(s).__name__}")
    for k in ("planned", "burnt", "mean_um", "std_um", "max_um", "time_s"):
        if k not in s:
            raise ResultError(f"{where}.{k} is missing")
    for k in ("planned", "burnt"):
        if not (isinstance(s[k], int) and not isinstance(s[k], bool) and s[k] >= 0):
            raise ResultError(f"{where}.{k} must be an integer >= 0, got {s[k]!r}")
    if s["burnt"] > s["planned"]:
        raise ResultError(f"{where}.burnt ({s['burnt']}) exceeds planned ({s['planned']})")
    for k in ("mean_um", "std_um", "max_um"):
        v = s[k]
        if s["burnt"] == 0:
            if v is not None:
                raise ResultError(f"{where}.{k} must be null when nothing was burnt, got {v!r}")
        elif not (_is_num(v) and v >= 0):
            raise ResultError(f"{where}.{k} must be a number >= 0 µm, got {v!r}")
    if not (_is_num(s["time_s"]) and s["time_s"] >= 0):
        raise ResultError(f"{where}.time_s must be a number >= 0 s, got {s['time_s']!r}")
    if s["burnt"] and not (s["mean_um"] <= s["max_um"] + 1e-9):
        raise ResultError(f"{where}.mean_um ({s['mean_um']}) exceeds max_um ({s['max_um']})")


def _check_point(v: Any, n: int, where: str, nullable: bool) -> None:
    if v is None and nullable:
        return
    if not (isinstance(v, list) and len(v) == n and all(_is_num(x) for x in v)):
        raise ResultError(f"{where} must be a list of {n} finite numbers{' or null' if nullable else ''}, got {v!r}")


def validate_result(result: Mapping[str, Any]) -> None:
    """Raise `ResultError` naming the first field that breaks the result.json shape (module doc)."""
    if not isinstance(result, Mapping):
        raise ResultError(f"a result must be an object, got {type(result).__name__}")
    for k in ("summary", "image_summary", "targets", "refusals", "scenario", "seed", "threshold_um", "rate_hz", "versions"):
        if k not in result:
            raise ResultError(f"result lacks the field {k!r}")
    if not (isinstance(result["scenario"], str) and result["scenario"]):
        raise ResultError(f"scenario must be a non-empty string, got {result['scenario']!r}")
    if not (isinstance(result["seed"], int) and not isinstance(result["seed"], bool)):
        raise ResultError(f"seed must be an integer, got {result['seed']!r}")
    for k in ("threshold_um", "rate_hz"):
        v = result[k]
        if v is not None and not (_is_num(v) and v > 0):
            raise ResultError(f"{k} must be a number > 0 or null, got {v!r}")
    if result["threshold_um"] is None and result["rate_hz"] is None:
        raise ResultError("threshold_um (automated) or rate_hz (manual) must be given")
    _check_summary(result["summary"], "summary")
    if result["image_summary"] is not None:
        _check_summary(result["image_summary"], "image_summary")
    targets = result["targets"]
    if not isinstance(targets, list):
        raise ResultError(f"targets must be a list, got {type(targets).__name__}")
    planned = result["summary"]["planned"]
    if len(targets) != planned:
        raise ResultError(f"targets has {len(targets)} entries, summary.planned is {planned}")
    ids, burnt, found = set(), 0, 0
    for i, t in enumerate(targets):
        where = f"targets[{i}]"
        if not isinstance(t, Mapping):
            raise ResultError(f"{where} must be an object")
        for k in ("id", "target_mm", "target_uv_mm", "burn_mm", "burn_uv_mm", "error_um", "image_error_um"):
            if k not in t:
                raise ResultError(f"{where}.{k} is missing")
        if not (isinstance(t["id"], int) and not isinstance(t["id"], bool)) or t["id"] in ids:
            raise ResultError(f"{where}.id must be a unique integer, got {t['id']!r}")
        ids.add(t["id"])
        _check_point(t["target_mm"], 3, f"{where}.target_mm", nullable=False)
        _check_point(t["target_uv_mm"], 2, f"{where}.target_uv_mm", nullable=False)
        _check_point(t["burn_mm"], 3, f"{where}.burn_mm", nullable=True)
        _check_point(t["burn_uv_mm"], 2, f"{where}.burn_uv_mm", nullable=True)
        for k in ("error_um", "image_error_um"):
            if t[k] is not None and not (_is_num(t[k]) and t[k] >= 0):
                raise ResultError(f"{where}.{k} must be a number >= 0 µm or null, got {t[k]!r}")
        if (t["burn_uv_mm"] is None) != (t["error_um"] is None):
            raise ResultError(f"{where}: error_um must be given exactly when burn_uv_mm is")
        burnt += t["error_um"] is not None
        found += t["image_error_um"] is not None
    if burnt != result["summary"]["burnt"]:
        raise ResultError(f"summary.burnt is {result['summary']['burnt']}, but {burnt} targets have an error_um")
    if result["image_summary"] is not None and found != result["image_summary"]["burnt"]:
        raise ResultError(
            f"image_summary.burnt is {result['image_summary']['burnt']}, but {found} targets have an image_error_um"
        )
    refusals = result["refusals"]
    counts_ok = isinstance(refusals, Mapping) and all(
        isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0 for k, v in refusals.items()
    )
    if not counts_ok:
        raise ResultError(f"refusals must map reason strings to counts >= 0, got {refusals!r}")
    versions = result["versions"]
    if not (isinstance(versions, Mapping) and all(isinstance(k, str) and isinstance(v, str) for k, v in versions.items())):
        raise ResultError(f"versions must map names to version strings, got {versions!r}")
    try:
        json.dumps(result, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ResultError(f"result is not plain JSON: {exc}") from None


def write_result(path: str | Path, result: Mapping[str, Any]) -> Path:
    """Validate and write result.json (pretty, no NaN)."""
    validate_result(result)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return p


def load_result(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        result = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultError(f"{p}: cannot read a result: {exc}") from None
    try:
        validate_result(result)
    except ResultError as exc:
        raise ResultError(f"{p}: {exc}") from None
    return result


# --- Table I -------------------------------------------------------------------------------------


def _fmt(x: float | None, nd: int = 1) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def paper_row(scenario: str, threshold_um: float, rate_hz: float):
    """The paper's (mean, std, max µm, time s) for this setting (None: not in Table I)."""
    row = PAPER_BY_SETTING.get(setting_of(
        {"scenario": scenario, "threshold_um": threshold_um, "rate_hz": rate_hz}))
    return None if row is None else (row.mean_um, row.std_um, row.max_um, row.time_s)


def format_row(result: Mapping[str, Any]) -> str:
    """The row `micron session` prints: setting, the simulated rig's fidelity, seed, burns, mean / std / max error (µm) and time (s),
    then the paper's figures for the same setting."""
    s = result.get("summary", {})
    def f(v, w=6, p=1):
        return f"{v:{w}.{p}f}" if isinstance(v, (int, float)) else f"{'-':>{w}}"
    line = (f"{result['scenario']:<9} {('%g Hz' % result['rate_hz']) if result['scenario'] == 'manual' else ('%g um' % result['threshold_um']):>7}"
            f"{('  %s rig' % result['fidelity']) if result.get('fidelity') else ''}  seed {result['seed']:<4} burnt {s.get('burnt', 0)}/{s.get('planned', 0)}"
            f"  mean {f(s.get('mean_um'))} um  std {f(s.get('std_um'))} um  max {f(s.get('max_um'))} um"
            f"  time {f(s.get('time_s'))} s")
    paper = paper_row(result["scenario"], result["threshold_um"], result["rate_hz"])
    if paper:
        line += f"   (paper: {paper[0]} / {paper[1]} / {paper[2]} um, {paper[3]} s)"
    return line


def _aggregate(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"mean": None, "spread": None, "n": 0}
    spread = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    return {"mean": float(np.mean(values)), "spread": spread, "n": len(values)}


def table1(results: Iterable[Mapping[str, Any]], source: str = "summary") -> tuple[str, dict[str, Any]]:
    """Aggregate trials per setting: the mean over trials of each trial's mean, std, max error and
    time, with the spread (sample standard deviation across trials), beside the paper's Table I.
    `source` is "summary" (true burns) or "image_summary" (image analysis, as the paper scored).
    Every paper row is listed (ours empty where no trial ran), then settings the paper lacks."""
    if source not in ("summary", "image_summary"):
        raise ResultError(f"source must be 'summary' or 'image_summary', got {source!r}")
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        validate_result(r)
        if r[source] is not None:
            groups.setdefault(setting_of(r), []).append(r[source])
    order = [row.setting for row in PAPER_TABLE1] + sorted(k for k in groups if k not in PAPER_BY_SETTING)
    rows = []
    for key in order:
        trials = groups.get(key, [])
        ours = None
        if trials:
            ours = {m: _aggregate([t[m] for t in trials if t[m] is not None]) for m in _METRICS}
        paper = PAPER_BY_SETTING.get(key)
        rows.append(
            {
                "setting": key,
                "label": _label(key),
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
    src = "true burns" if table_json.get("source") == "summary" else "image analysis"
    ax.set_title(f"Average error per setting (ours: {src})")
    ax.legend()
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png")
    return p


__all__ = [
    "PAPER_TABLE1",
    "PAPER_BY_SETTING",
    "PaperRow",
    "build_result",
    "default_versions",
    "fig8_png",
    "format_row",
    "load_result",
    "setting_of",
    "table1",
    "validate_result",
    "write_result",
]
