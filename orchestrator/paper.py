"""The paper's Table I (FIGURES.md) and the setting keys that name its rows."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping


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


def label(setting: str) -> str:
    """The words a table shows for a setting: the paper's label, or the key itself."""
    row = PAPER_BY_SETTING.get(setting)
    return row.label if row else setting.replace("_", " ")


def paper_row(scenario: str, threshold_um: float, rate_hz: float):
    """The paper's (mean, std, max µm, time s) for this setting (None: not in Table I)."""
    row = PAPER_BY_SETTING.get(setting_of(
        {"scenario": scenario, "threshold_um": threshold_um, "rate_hz": rate_hz}))
    return None if row is None else (row.mean_um, row.std_um, row.max_um, row.time_s)
