"""The words and limits the messages share: refusal reasons, phases, driver states, the largest
threshold and rate a session may ask for."""
from __future__ import annotations

MAX_THRESHOLD_UM = 1000.0     # a firing threshold above 1 mm is no aim at all
MAX_RATE_HZ = 50.0           # manual repetition rate: a 20 ms pulse leaves no room above this

BEAM_REASONS = ("ok", "not_found", "saturated", "low_contrast", "ambiguous", "no_frame", "processing_error")
# The controller's interlock refusals (ControllerState.refusals) and the device's own (LaserEvent.refusals,
# DeviceStatus.refusals): the device re-checks every shot from its own state, trusting no sender.
REFUSAL_REASONS = ("vision_stale", "beam_invalid", "depth_out_of_range", "tracker_unhealthy",
                   "target_not_in_plan", "target_already_burnt", "in_avoidance_zone", "not_treating",
                   "operator_enable_released", "device_disabled", "laser_not_armed", "pulse_in_progress")
DEVICE_REFUSAL_REASONS = (
    "permit_denied",             # the session's permit is not held (never granted, withdrawn, or lapsed)
    "arm_not_requested",         # the controller's arm request is not current (none, released, or lapsed)
    "operator_enable_released",  # the operator's enable (held, inside the permit) is not current
    "stale_shot",                # the fire's stamp is older than the device allows
    "shot_from_future",          # the fire's stamp is ahead of the device clock
    "duplicate_shot",            # a shot id not above every shot id seen in this run
    "no_plan",                   # the session gave the device no plan for this run
    "target_not_in_plan",
    "target_already_burnt",
    "no_pose",                   # the device has no ASAP pose to aim check with
    "beam_off_target",           # the beam from the device's own pose is not within tolerance of the target
    "in_avoidance_zone",
    "tracker_unhealthy",         # tracking: no fresh healthy eye transform to move the plan with
    "pulse_in_progress",
    "device_inactive",
)
# The pipeline a session runs (SessionCommand.algorithm, passed on in VisionRequest and ControllerProgram):
# "micron" is this project's own; "paper" the paper's section II as written (docs/paper-baseline.md).
ALGORITHMS = ("micron", "paper")
PHASES = ("idle", "calibrate", "reconstruct", "plan", "treat", "report", "done", "paused", "aborted")
DRIVER_STATES = ("unconfigured", "inactive", "active", "finalized", "disconnected", "error")
