"""The programs the controller runs: hold a pose, follow a trajectory, treat a list of targets."""
from __future__ import annotations

from dataclasses import dataclass

from .trigger import AUTOMATED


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
