"""The per-trial numbers of the paper's Table I, as the scoring service's Score and result.json both
carry them. MATLAB's conventions, which the paper used: `std_um` is the sample standard deviation
(ddof = 1; 0 for a single burn); NaN errors (not burnt, or not found) are left out of mean/std/max
and `burnt` counts the others."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Summary:
    """Per-trial numbers of the paper's Table I (errors in µm). NaN when nothing was burnt."""

    planned: int
    burnt: int
    mean_um: float
    std_um: float
    max_um: float

    def as_dict(self) -> dict:
        """JSON-ready: NaN becomes None."""
        f = lambda x: None if not math.isfinite(x) else float(x)  # noqa: E731
        return {
            "planned": int(self.planned),
            "burnt": int(self.burnt),
            "mean_um": f(self.mean_um),
            "std_um": f(self.std_um),
            "max_um": f(self.max_um),
        }


def summarize(errors_um: np.ndarray | Sequence[float]) -> Summary:
    """Summary of per-target errors (NaN = not burnt / not found)."""
    e = np.asarray(errors_um, dtype=float).reshape(-1)
    ok = e[np.isfinite(e)]
    if ok.size == 0:
        return Summary(len(e), 0, math.nan, math.nan, math.nan)
    std = float(np.std(ok, ddof=1)) if ok.size > 1 else 0.0
    return Summary(len(e), int(ok.size), float(ok.mean()), std, float(ok.max()))
