"""One typed class per message. Field specs carry the units and docs that docs/protocol.md shows.

Callers use `from protocol import messages as m; m.AsapPose`: every message and shared word is
named here, whichever module of the package defines it (device, perception, control, session,
truth; vocab for the words and limits they share)."""
from __future__ import annotations

from protocol.codec import Message
from protocol.messages.vocab import (ALGORITHMS, BEAM_REASONS, DEVICE_REFUSAL_REASONS, DRIVER_STATES, MAX_RATE_HZ,
                                     MAX_THRESHOLD_UM, PHASES, REFUSAL_REASONS)
from protocol.messages.device import (AsapPose, CameraFrame, LaserEvent, DeviceStatus, Goal, LaserFire,
                                      DeviceEnable, ArmRequest, SessionPermit, OperatorTargets, SimReset)
from protocol.messages.perception import (BurnSeen, VisionResult, Calibration, Surface, VisionRequest, VisionReply,
                                          TrackerPose)
from protocol.messages.control import Waypoint, Zone, DevicePlan, ControllerProgram, ControllerState
from protocol.messages.session import (SessionCommand, start_problem, Target, Plan, SessionState,
                                       SessionProgress, Heartbeat, ServiceStatus)
from protocol.messages.truth import SimTruth, SimBurn, SimPostopRequest, SimPostop, TargetScore, Score

# In the order of the imports above (device first, truth last): docs/protocol.md lists them so.
ALL_MESSAGES: tuple[type[Message], ...] = tuple(
    c for c in list(globals().values()) if isinstance(c, type) and issubclass(c, Message) and c is not Message)
REGISTRY: dict[str, type[Message]] = {c.SCHEMA: c for c in ALL_MESSAGES}

__all__ = ["Message", "ALGORITHMS", "BEAM_REASONS", "DEVICE_REFUSAL_REASONS", "DRIVER_STATES", "MAX_RATE_HZ",
           "MAX_THRESHOLD_UM", "PHASES", "REFUSAL_REASONS", "start_problem", "ALL_MESSAGES", "REGISTRY",
           *(c.__name__ for c in ALL_MESSAGES)]
