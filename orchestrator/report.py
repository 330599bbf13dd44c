"""result.json: builder, validator, file I/O (the paper's table beside ours: table1.py).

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
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from orchestrator.errors import ResultError
from orchestrator.paper import setting_of
from protocol import messages as m
from protocol.summary import summarize

SCHEMA = "micron.result"
SCHEMA_VERSION = 1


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
        if score.photo_summary:     # the post-operative photograph, registered as the paper's lab would
            extra["photo_summary"] = dict(score.photo_summary)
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
