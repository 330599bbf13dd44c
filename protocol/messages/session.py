"""The session's commands, plan, state and progress; every service's heartbeat and status."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Invalid, Message
from protocol.messages.control import Zone
from protocol.messages.vocab import ALGORITHMS, MAX_RATE_HZ, MAX_THRESHOLD_UM, PHASES


# ---------------------------------------------------------------- session

@dataclass
class SessionCommand(Message):
    """Drive the session: start (with its parameters), pause, resume, abort."""
    SCHEMA = "micron.SessionCommand"
    command: str = F("str", choices=("start", "pause", "resume", "abort"))
    scenario: str = F("str")
    threshold_um: float = F("float", unit="um")
    rate_hz: float = F("float", unit="Hz")
    seed: int = F("int")
    pattern: str = F("str", doc="pattern file path or '' for the paper's rings")
    out_dir: str = F("str")
    request_id: int = F("int")
    until: str = F("str", choices=("", "reconstruct"), doc="'' for the whole session; 'reconstruct' stops after it")
    fidelity: str = F("str", default="ideal", doc="the simulated rig: ideal (default), realistic, or "
                      "realistic-<effect>-... with those effects off (ignored by real hardware)")
    algorithm: str = F("str", default="micron", choices=ALGORITHMS, doc="the pipeline: micron (this project's, "
                       "default) or paper (the paper's section II as written); vision and the controller get it "
                       "with their requests and programs")
    calibration: str = F("str", default="", doc="a saved calibration.json to use instead of the calibration scan "
                         "('' to calibrate); valid only while the cameras and the tool are as they were then")

    def validate(self) -> None:
        if self.command != "start":
            return
        problem = start_problem(self.scenario, self.threshold_um, self.rate_hz, self.seed)
        if problem:
            raise Invalid(*problem)


def start_problem(scenario: str, threshold_um: float, rate_hz: float, seed: int) -> tuple[str, str] | None:
    """(field, reason) for session parameters that make no sense, else None: shared by the CLI, the web
    page and the decoder of `session/cmd`."""
    import math
    if not scenario:
        return "scenario", "empty"
    if not (math.isfinite(threshold_um) and 0.0 < threshold_um <= MAX_THRESHOLD_UM):
        return "threshold_um", f"{threshold_um} is not a finite number in (0, {MAX_THRESHOLD_UM:g}] um"
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= MAX_RATE_HZ):
        return "rate_hz", f"{rate_hz} is not a finite number in (0, {MAX_RATE_HZ:g}] Hz"
    if not 0 <= seed < 2 ** 32:
        return "seed", f"{seed} is not in [0, 2^32)"
    return None


@dataclass
class Target(Message):
    SCHEMA = "micron.Target"
    target_id: int = F("int")
    uv_mm: np.ndarray = A((2,), unit="mm", doc="surface coordinates")
    p_mm: np.ndarray = A((3,), unit="mm", doc="ASAP frame, on the plane")


@dataclass
class Plan(Message):
    SCHEMA = "micron.Plan"
    plan_id: int = F("int")
    stamp_ns: int = F("int", unit="ns", doc="device time the plan was made (the tracker's reference)")
    targets: list = F("list", item=F("msg", msg=Target).metadata["spec"])
    zones: list = F("list", item=F("msg", msg=Zone).metadata["spec"])
    threshold_um: float = F("float", unit="um")
    surface_id: int = F("int")


@dataclass
class SessionState(Message):
    SCHEMA = "micron.SessionState"
    stamp_ns: int = F("int", unit="ns", doc="device time of the latest progress")
    phase: str = F("str", choices=PHASES)
    scenario: str = F("str")
    seed: int = F("int")
    threshold_um: float = F("float", unit="um")
    planned: int = F("int")
    burnt: int = F("int")
    running_mean_um: float = F("float", unit="um", doc="-1 before the first burn")
    out_dir: str = F("str")
    detail: str = F("str")



@dataclass
class SessionProgress(Message):
    """What the session is doing now and how far it is: the CLI's and the monitors' progress line."""
    SCHEMA = "micron.SessionProgress"
    stamp_ns: int = F("int", unit="ns", doc="device time of the latest progress")
    out_dir: str = F("str", doc="the session this belongs to (as in SessionState)")
    phase: str = F("str", choices=PHASES)
    activity: str = F("str", doc="what is being done, in words: 'calibration scan', 'treatment', ...")
    unit: str = F("str", doc="what done and total count: 'tip samples', 'beam spots', 'targets burnt'; '' none")
    done: float = F("float")
    total: float = F("float", doc="planned amount; 0 when not known")
    error_um: float = F("float", unit="um", doc="mean error of the burns so far, -1 before the first")
    note: str = F("str", doc="a short figure beside the count ('' none)")

# ---------------------------------------------------------------- every service

@dataclass
class Heartbeat(Message):
    """Liveness of a service, once a second."""
    SCHEMA = "micron.Heartbeat"
    service: str = F("str")
    pid: int = F("int")
    version: str = F("str")
    uptime_s: float = F("float", unit="s")
    wall_ns: int = F("int", unit="ns", doc="the service's wall clock (only for liveness)")
    rejected: int = F("int", doc="malformed messages rejected so far")


@dataclass
class ServiceStatus(Message):
    """Counters a service keeps: rejected messages by key and reason, the last rejection."""
    SCHEMA = "micron.ServiceStatus"
    service: str = F("str")
    rejected_by_key: dict = F("dict", doc="key -> count")
    last_error: str = F("str")
    stats: dict = F("dict", doc="service-specific counters")
