"""The interlock: the laser fires only when every condition holds (fail closed).

The reason names are part of the protocol. The decision is the controller's alone: the fire command
carries no conditions, and the device re-checks each shot from its own state (services/device/safety.py),
so nothing the controller asserts about itself can make the device fire.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

VISION_STALE = "vision_stale"
BEAM_INVALID = "beam_invalid"
DEPTH_OUT_OF_RANGE = "depth_out_of_range"
TRACKER_UNHEALTHY = "tracker_unhealthy"
TARGET_NOT_IN_PLAN = "target_not_in_plan"
TARGET_ALREADY_BURNT = "target_already_burnt"
IN_AVOIDANCE_ZONE = "in_avoidance_zone"
NOT_TREATING = "not_treating"
OPERATOR_ENABLE_RELEASED = "operator_enable_released"

REASONS = (
    VISION_STALE,
    BEAM_INVALID,
    DEPTH_OUT_OF_RANGE,
    TRACKER_UNHEALTHY,
    TARGET_NOT_IN_PLAN,
    TARGET_ALREADY_BURNT,
    IN_AVOIDANCE_ZONE,
    NOT_TREATING,
    OPERATOR_ENABLE_RELEASED,
)

TREAT_PHASE = "treat"
# Two frame periods at 30 Hz (33.4 ms each, rounded up), by stamps.
DEFAULT_VISION_STALE_AFTER_NS = 66_800_000


@dataclass(frozen=True)
class FireConditions:
    """Everything the fire decision rests on, at one stamp. Positions ASAP mm."""

    stamp_ns: int  # the decision's stamp (pose tick)
    vision_frame_stamp_ns: int | None  # stamp of the latest vision frame received (valid beam or not)
    beam_valid: bool  # did that latest frame see the beam
    beam_mm: tuple[float, float, float] | None  # filtered beam estimate at stamp_ns
    d_tip_mm: float | None  # tip-to-surface distance along the probe (signed, eq. 14)
    d_lim_mm: float
    depth_tolerance_mm: float
    tracking: bool
    tracker_healthy: bool
    target_id: int | None
    plan_target_ids: tuple[int, ...]
    burnt_target_ids: tuple[int, ...]
    avoidance_zones: tuple[tuple[tuple[float, float, float], float], ...] = ()  # ((centre_mm), radius_mm)
    plane_normal: tuple[float, float, float] | None = None  # zones are disks in this plane
    phase: str = ""
    operator_enable: bool = False
    vision_stale_after_ns: int = DEFAULT_VISION_STALE_AFTER_NS


@dataclass(frozen=True)
class Decision:
    ok: bool
    refusals: list[str] = field(default_factory=list)


def _in_zone(beam, centre, radius_mm, normal) -> bool:
    d = np.asarray(beam, dtype=float) - np.asarray(centre, dtype=float)
    if normal is not None:
        n = np.asarray(normal, dtype=float)
        n = n / np.linalg.norm(n)
        d = d - float(d @ n) * n  # a disk on the surface: distance measured in the plane
    return float(np.linalg.norm(d)) <= float(radius_mm)


def evaluate(c: FireConditions, now_ns: int | None = None) -> list[str]:
    """The reasons to refuse (empty: fire allowed), in REASONS order. now_ns overrides c.stamp_ns for
    the staleness check (the device's clock at receipt)."""
    now = c.stamp_ns if now_ns is None else int(now_ns)
    out: list[str] = []
    if c.vision_frame_stamp_ns is None or now - c.vision_frame_stamp_ns > c.vision_stale_after_ns:
        out.append(VISION_STALE)
    if not c.beam_valid or c.beam_mm is None or not all(math.isfinite(v) for v in c.beam_mm):
        out.append(BEAM_INVALID)
    if (c.d_tip_mm is None or not math.isfinite(c.d_tip_mm)
            or abs(c.d_tip_mm - c.d_lim_mm) > c.depth_tolerance_mm):
        out.append(DEPTH_OUT_OF_RANGE)
    if c.tracking and not c.tracker_healthy:
        out.append(TRACKER_UNHEALTHY)
    if c.target_id is None or c.target_id not in c.plan_target_ids:
        out.append(TARGET_NOT_IN_PLAN)
    if c.target_id is not None and c.target_id in c.burnt_target_ids:
        out.append(TARGET_ALREADY_BURNT)
    if c.beam_mm is not None and any(_in_zone(c.beam_mm, ctr, r, c.plane_normal) for ctr, r in c.avoidance_zones):
        out.append(IN_AVOIDANCE_ZONE)
    if c.phase != TREAT_PHASE:
        out.append(NOT_TREATING)
    if not c.operator_enable:
        out.append(OPERATOR_ENABLE_RELEASED)
    return out


class Interlock:
    """Evaluates FireConditions and counts every refusal by reason."""

    def __init__(self):
        self.counts: dict[str, int] = {r: 0 for r in REASONS}

    def check(self, conditions: FireConditions, count: bool = True) -> Decision:
        refusals = evaluate(conditions)
        if count:
            for r in refusals:
                self.counts[r] += 1
        return Decision(not refusals, refusals)

