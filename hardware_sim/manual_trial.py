"""Measure the simulated unaided (manual) trials: laser fired at a fixed rate, operator aiming.

    python -m hardware_sim.manual_trial --rate 1.0 --seeds 1 2 3

Paper, Table I: manual 1.0 Hz 104 +- 55 um (max 265), 0.5 Hz 102 +- 57 um. The operator's parameters
were tuned once, at 1.0 Hz, for a mean near 100 um (the brief: between 60 and 160 um).
The pattern is the paper's, from the planner (orchestrator.patterns.paper_pattern): 32 targets
about 600 um apart on circles of 1, 2 and 3 mm diameter (5 + 11 + 16), around the neutral aim
point, in surface coordinates; every ring starts on +u (the operator's trial, not staggered).
"""
from __future__ import annotations

import argparse

import numpy as np

from orchestrator.patterns import paper_pattern

from .world import World

def ring_targets_uv(centre_uv_mm: np.ndarray) -> np.ndarray:
    return paper_pattern(stagger=False).targets_uv_mm + np.asarray(centre_uv_mm)[None, :2]


def run_manual_trial(seed: int = 1, rate_hz: float = 1.0, scenario: str = "manual") -> dict:
    """One trial: 32 targets, a pulse every 1/rate s (first after one period); errors in um."""
    w = World.from_scenario(scenario, seed=seed)
    rest = w.eye.rest_pose
    centre_uv = rest.to_eye(w.aim_point_mm)[:2]
    targets_uv = ring_targets_uv(centre_uv)
    targets_w = rest.to_world(w.eye.uv_to_eye(targets_uv))
    w.set_operator_targets(targets_w)
    w.set_laser_armed(True)
    period_ticks = int(round(1e9 / rate_hz / w.tick_ns))
    n = len(targets_uv)
    tick = 0
    while len(w.laser.burns) < n:
        w.step()
        tick += 1
        if tick % period_ticks == 0:
            w.request_fire()
        if tick > (n + 2) * period_ticks:
            raise RuntimeError("trial did not finish")
    burns_uv = np.array([b.center_uv_mm for b in w.laser.burns])
    err_um = np.linalg.norm(burns_uv - targets_uv, axis=1) * 1e3
    return {"seed": seed, "rate_hz": rate_hz, "mean_um": float(err_um.mean()), "std_um": float(err_um.std(ddof=1)),
            "max_um": float(err_um.max()), "time_s": w.t_s, "errors_um": err_um}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    a = ap.parse_args()
    allerr = []
    for s in a.seeds:
        r = run_manual_trial(s, a.rate)
        allerr.append(r["errors_um"])
        print(f"seed {s}: mean {r['mean_um']:.0f} um, std {r['std_um']:.0f}, max {r['max_um']:.0f}, time {r['time_s']:.1f} s")
    e = np.concatenate(allerr)
    print(f"all {len(a.seeds)} trials at {a.rate} Hz: mean {e.mean():.0f} um, std {e.std(ddof=1):.0f}, max {e.max():.0f} "
          f"(paper 1.0 Hz: 104 +- 55, max 265; 0.5 Hz: 102 +- 57, max 250)")


if __name__ == "__main__":
    main()
