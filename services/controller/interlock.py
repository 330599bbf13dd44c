"""The interlock: the laser fires only when every condition holds (fail closed).

The reason names are part of the protocol. The core's fire request carries the conditions as a dict
(conditions_to_dict); the controller node evaluates them again at the pose's stamp and sends the
device one boolean per condition (LaserFire.conditions), and the device refuses a command unless all
are true (services/device/core.fire_refusals).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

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


    def to_dict(self) -> dict:
        return conditions_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FireConditions":
        return conditions_from_dict(d)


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


# --- the wire form ------------------------------------------------------------------------------
def conditions_to_dict(c: FireConditions) -> dict:
    """Plain types only (ints, floats, bools, strs, lists, None), for msgpack."""
    return {
        "stamp_ns": int(c.stamp_ns),
        "vision_frame_stamp_ns": None if c.vision_frame_stamp_ns is None else int(c.vision_frame_stamp_ns),
        "beam_valid": bool(c.beam_valid),
        "beam_mm": None if c.beam_mm is None else [float(v) for v in c.beam_mm],
        "d_tip_mm": None if c.d_tip_mm is None else float(c.d_tip_mm),
        "d_lim_mm": float(c.d_lim_mm),
        "depth_tolerance_mm": float(c.depth_tolerance_mm),
        "tracking": bool(c.tracking),
        "tracker_healthy": bool(c.tracker_healthy),
        "target_id": None if c.target_id is None else int(c.target_id),
        "plan_target_ids": [int(i) for i in c.plan_target_ids],
        "burnt_target_ids": [int(i) for i in c.burnt_target_ids],
        "avoidance_zones": [[[float(v) for v in ctr], float(r)] for ctr, r in c.avoidance_zones],
        "plane_normal": None if c.plane_normal is None else [float(v) for v in c.plane_normal],
        "phase": str(c.phase),
        "operator_enable": bool(c.operator_enable),
        "vision_stale_after_ns": int(c.vision_stale_after_ns),
    }


def _vec3(name, v, optional=True):
    if v is None:
        if optional:
            return None
        raise ValueError(f"{name}: required, got None")
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"{name}: expected 3 numbers, got {v!r}")
    return tuple(_float(f"{name}[{i}]", x) for i, x in enumerate(v))


def _bool(name, v):
    if not isinstance(v, bool):
        raise ValueError(f"{name}: expected a bool, got {v!r}")
    return v


def _int(name, v, optional=False):
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{name}: expected an int, got {v!r}")
    return v


def _float(name, v, optional=False):
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    return float(v)


def conditions_from_dict(d: dict) -> FireConditions:
    """Inverse of conditions_to_dict; raises ValueError naming the field on anything malformed."""
    if not isinstance(d, dict):
        raise ValueError(f"conditions: expected a dict, got {type(d).__name__}")
    known = {f.name for f in fields(FireConditions)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"conditions: unknown fields {sorted(unknown)}")
    required = {"stamp_ns", "vision_frame_stamp_ns", "beam_valid", "beam_mm", "d_tip_mm", "d_lim_mm",
                "depth_tolerance_mm", "tracking", "tracker_healthy", "target_id", "plan_target_ids",
                "burnt_target_ids"}
    missing = required - set(d)
    if missing:
        raise ValueError(f"conditions: missing fields {sorted(missing)}")
    zones = []
    for i, z in enumerate(d.get("avoidance_zones", [])):
        if not isinstance(z, (list, tuple)) or len(z) != 2:
            raise ValueError(f"avoidance_zones[{i}]: expected [centre_mm, radius_mm], got {z!r}")
        zones.append((_vec3(f"avoidance_zones[{i}].centre", z[0], optional=False),
                      _float(f"avoidance_zones[{i}].radius", z[1])))
    for key in ("plan_target_ids", "burnt_target_ids"):
        if not isinstance(d[key], (list, tuple)):
            raise ValueError(f"{key}: expected a list of ints, got {d[key]!r}")
    phase = d.get("phase", "")
    if not isinstance(phase, str):
        raise ValueError(f"phase: expected a str, got {phase!r}")
    return FireConditions(
        stamp_ns=_int("stamp_ns", d["stamp_ns"]),
        vision_frame_stamp_ns=_int("vision_frame_stamp_ns", d["vision_frame_stamp_ns"], optional=True),
        beam_valid=_bool("beam_valid", d["beam_valid"]),
        beam_mm=_vec3("beam_mm", d["beam_mm"]),
        d_tip_mm=_float("d_tip_mm", d["d_tip_mm"], optional=True),
        d_lim_mm=_float("d_lim_mm", d["d_lim_mm"]),
        depth_tolerance_mm=_float("depth_tolerance_mm", d["depth_tolerance_mm"]),
        tracking=_bool("tracking", d["tracking"]),
        tracker_healthy=_bool("tracker_healthy", d["tracker_healthy"]),
        target_id=_int("target_id", d["target_id"], optional=True),
        plan_target_ids=tuple(_int(f"plan_target_ids[{i}]", v) for i, v in enumerate(d["plan_target_ids"])),
        burnt_target_ids=tuple(_int(f"burnt_target_ids[{i}]", v) for i, v in enumerate(d["burnt_target_ids"])),
        avoidance_zones=tuple(zones),
        plane_normal=_vec3("plane_normal", d.get("plane_normal")),
        phase=phase,
        operator_enable=_bool("operator_enable", d.get("operator_enable", False)),
        vision_stale_after_ns=_int("vision_stale_after_ns",
                                   d.get("vision_stale_after_ns", DEFAULT_VISION_STALE_AFTER_NS)),
    )


# The brief's short name for the inverse of conditions_to_dict.
from_dict = conditions_from_dict
