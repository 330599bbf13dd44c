"""The programs the controller runs (hold a pose, follow a trajectory, treat a list of targets), their
checks and defaults (`checked`), and where a trajectory is at a given time (`interpolate`)."""
from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from .trigger import AUTOMATED, MANUAL


@dataclass(frozen=True)
class Hold:
    """Hold the tip at tip_mm with the probe through rcm_mm (no servo, no firing)."""

    tip_mm: tuple
    rcm_mm: tuple


@dataclass(frozen=True)
class Trajectory:
    """Tip and RCM interpolated linearly in time from the program start: [(t_s, tip_mm, rcm_mm), ...]
    with t_s increasing. Before the first waypoint the first is held, after the last the last (done)."""

    waypoints: tuple


@dataclass(frozen=True)
class Treat:
    """Burn targets_mm (N, 3) (ASAP mm at plan time, on the plane) one after the other.

    threshold_um, d_lim_mm and rate_hz default to the config's; rcm_mm is required. avoidance_zones are
    disks on the surface [(centre_mm, radius_mm)]; with tracking, targets, zones and plane move with the
    eye's published transform."""

    targets_mm: object
    target_ids: tuple
    threshold_um: float | None = None
    d_lim_mm: float | None = None
    rcm_mm: tuple | None = None
    mode: str = AUTOMATED
    rate_hz: float | None = None
    avoidance_zones: tuple = ()
    tracking: bool = False


def vec3(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {v!r}")
    return a


def checked(program, cfg: dict, has_plane: bool):
    """The program with its numbers checked and its defaults (the config's) filled in."""
    if isinstance(program, Hold):
        return Hold(vec3("tip_mm", program.tip_mm), vec3("rcm_mm", program.rcm_mm))
    if isinstance(program, Trajectory):
        return _checked_trajectory(program)
    if isinstance(program, Treat):
        return _checked_treat(program, cfg, has_plane)
    raise TypeError(f"unknown program {type(program).__name__}; expected Hold, Trajectory or Treat")


def _checked_trajectory(p: Trajectory) -> Trajectory:
    wps = []
    for i, w in enumerate(p.waypoints):
        t_s, tip, rcm = w
        wps.append((float(t_s), vec3(f"waypoints[{i}].tip_mm", tip), vec3(f"waypoints[{i}].rcm_mm", rcm)))
    if not wps:
        raise ValueError("Trajectory needs at least one waypoint")
    if any(b[0] <= a[0] for a, b in zip(wps, wps[1:])):
        raise ValueError("Trajectory waypoint times must increase strictly")
    return Trajectory(tuple(wps))


def _checked_treat(p: Treat, cfg: dict, has_plane: bool) -> Treat:
    targets = np.asarray(p.targets_mm, dtype=float)
    if targets.ndim != 2 or targets.shape[1] != 3 or len(targets) == 0 or not np.all(np.isfinite(targets)):
        raise ValueError(f"Treat.targets_mm: expected a finite (N, 3) array, got shape {targets.shape}")
    ids = tuple(int(i) for i in p.target_ids)
    if len(ids) != len(targets) or len(set(ids)) != len(ids):
        raise ValueError("Treat.target_ids: one unique id per target")
    if p.rcm_mm is None:
        raise ValueError("Treat.rcm_mm is required")
    if not has_plane:
        raise ValueError("Treat needs a plane: call set_plane first")
    if p.mode not in (AUTOMATED, MANUAL):
        raise ValueError(f"Treat.mode must be {AUTOMATED!r} or {MANUAL!r}, not {p.mode!r}")
    zones = []
    for i, z in enumerate(p.avoidance_zones):
        c, r = z
        if not float(r) > 0:
            raise ValueError(f"Treat.avoidance_zones[{i}]: radius must be > 0")
        zones.append((vec3(f"avoidance_zones[{i}].centre_mm", c), float(r)))
    return Treat(
        targets_mm=targets, target_ids=ids,
        threshold_um=float(cfg["threshold_um"] if p.threshold_um is None else p.threshold_um),
        d_lim_mm=float(cfg["d_lim_mm"] if p.d_lim_mm is None else p.d_lim_mm),
        rcm_mm=vec3("Treat.rcm_mm", p.rcm_mm), mode=p.mode,
        rate_hz=float(cfg["manual_rate_hz"] if p.rate_hz is None else p.rate_hz),
        avoidance_zones=tuple(zones), tracking=bool(p.tracking))


def interpolate(prog: Trajectory, t_s: float):
    """(tip, rcm, done) of a checked trajectory t_s after its start."""
    wps = prog.waypoints
    if t_s <= wps[0][0]:
        return wps[0][1], wps[0][2], len(wps) == 1
    if t_s >= wps[-1][0]:
        return wps[-1][1], wps[-1][2], True
    times = [w[0] for w in wps]
    i = bisect.bisect_right(times, t_s)
    (t0, a0, r0), (t1, a1, r1) = wps[i - 1], wps[i]
    w = (t_s - t0) / (t1 - t0)
    return (1 - w) * a0 + w * a1, (1 - w) * r0 + w * r1, False
