"""What the controller puts out: goal commands, fire requests, burn records and its state."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .interlock import FireConditions


@dataclass(frozen=True)
class GoalCommand:
    stamp_ns: int
    tip_mm: np.ndarray
    rcm_mm: np.ndarray
    offset_mm: np.ndarray  # the calibrated offset the device should use to place the tip
    mode: str  # "hold", "trajectory", "eq12", "servo", "firing" (held still while the pulse runs), "paused", "done"


@dataclass(frozen=True)
class FireRequest:
    stamp_ns: int
    shot_id: int
    target_id: int
    target_index: int
    target_mm: np.ndarray
    conditions: FireConditions  # what the interlock passed: the controller's record of why it fired (not sent)


@dataclass(frozen=True)
class TickOutput:
    goal: GoalCommand | None
    fire: FireRequest | None = None


@dataclass(frozen=True)
class BurnRecord:
    shot_id: int
    target_id: int
    target_index: int
    burn_id: object
    fire_stamp_ns: int
    event_stamp_ns: int
    filtered_error_um: float | None  # controller's estimate when it fired
    measured_error_um: float | None  # latest frame's measured error when it fired


@dataclass(frozen=True)
class ControllerState:
    stamp_ns: int | None
    program: str  # "none", "hold", "trajectory", "treat"
    program_done: bool
    progress: float
    fault: str | None
    goal_mode: str | None
    target_index: int | None
    target_id: int | None
    beam_error_um: float | None  # filtered (estimate vs current target), in-plane
    measured_error_um: float | None  # latest valid frame vs current target, in-plane
    d_tip_mm: float | None
    armed: bool
    trigger_state: str | None
    beam_visible: bool
    bias_um: float | None  # |vision - geometry| bias learnt by the filter
    bias_sigma_um: float | None  # its standard deviation
    refusal_counts: dict
    disarm_count: int
    burns_done: int
    burns_planned: int
    tip_discrepancy_um: float | None  # vision tip vs ASAP tip at the same frame (diagnostic)
    unexpected_laser_events: int
    device_refusal_counts: dict  # reasons the device gave for refusing our fire commands

    def to_dict(self) -> dict:
        """Plain types for publishing."""
        return dataclasses.asdict(self)
