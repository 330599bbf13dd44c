"""The controller's program (what to run) and its state (how the loop goes)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Invalid, Message
from protocol.messages.vocab import ALGORITHMS, MAX_RATE_HZ, MAX_THRESHOLD_UM


# ---------------------------------------------------------------- controller

@dataclass
class Waypoint(Message):
    SCHEMA = "micron.Waypoint"
    t_s: float = F("float", unit="s", doc="time from the program start")
    tip_mm: np.ndarray = A((3,), unit="mm")
    rcm_mm: np.ndarray = A((3,), unit="mm")


@dataclass
class Zone(Message):
    SCHEMA = "micron.Zone"
    center_mm: np.ndarray = A((3,), unit="mm")
    radius_mm: float = F("float", unit="mm", doc="> 0")

    def validate(self) -> None:
        if not self.radius_mm > 0:
            raise Invalid("radius_mm", f"{self.radius_mm} is not > 0")


@dataclass
class DevicePlan(Message):
    """What the device checks each shot against: the session's calibration, plane and targets."""
    SCHEMA = "micron.DevicePlan"
    plan_id: int = F("int")
    tip_offset_mm: np.ndarray = A((3,), unit="mm", doc="calibrated tool offset, platform frame")
    plane_normal: np.ndarray = A((3,), doc="reconstructed plane's unit normal")
    plane_point_mm: np.ndarray = A((3,), unit="mm", doc="a point on the plane")
    target_ids: np.ndarray = A((None,), dtype="int64")
    targets_mm: np.ndarray = A((None, 3), unit="mm", doc="on the plane, at plan time")
    zones: list = F("list", item=F("msg", msg=Zone).metadata["spec"], doc="avoidance disks on the plane")
    tolerance_um: float = F("float", unit="um", doc="the largest in-plane distance from its beam to the target "
                            "at which the device fires")
    tracking: bool = F("bool", doc="move targets, zones and plane with the tracker's eye transform")

    def validate(self) -> None:
        if len(self.target_ids) != len(self.targets_mm) or len(set(self.target_ids.tolist())) != len(self.target_ids):
            raise Invalid("target_ids", "one unique id per target")
        if abs(float(np.linalg.norm(self.plane_normal)) - 1.0) > 1e-6:
            raise Invalid("plane_normal", "not a unit vector")
        if not 0.0 < self.tolerance_um <= 10 * MAX_THRESHOLD_UM:
            raise Invalid("tolerance_um", f"{self.tolerance_um} is not in (0, {10 * MAX_THRESHOLD_UM:g}]")
        if float(np.linalg.norm(self.tip_offset_mm)) < 1.0:
            raise Invalid("tip_offset_mm", "shorter than 1 mm: not a tool")


@dataclass
class ControllerProgram(Message):
    """What the controller runs next: hold, a trajectory, treat a plan, or stop; or `pause` (hold the
    running program where it is, fire nothing) and `resume` (go on with it)."""
    SCHEMA = "micron.ControllerProgram"
    VERSION = 2
    program_id: int = F("int")
    kind: str = F("str", choices=("hold", "trajectory", "treat", "stop", "pause", "resume"))
    waypoints: list = F("list", item=F("msg", msg=Waypoint).metadata["spec"])
    targets_mm: np.ndarray = A((None, 3), unit="mm")
    target_ids: np.ndarray = A((None,), dtype="int64")
    threshold_um: float = F("float", unit="um")
    d_lim_mm: float = F("float", unit="mm")
    rcm_mm: np.ndarray = A((3,), unit="mm")
    mode: str = F("str", choices=("automated", "manual"))
    rate_hz: float = F("float", unit="Hz", doc="manual firing rate")
    zones: list = F("list", item=F("msg", msg=Zone).metadata["spec"])
    tracking: bool = F("bool")
    calibration_id: int = F("int", doc="the controller waits until it holds this calibration (-1: none)")
    surface_id: int = F("int", doc="likewise the surface (-1: none)")
    operator_enable: bool = F("bool", doc="the operator's enable (foot switch)")
    run_id: int = F("int", default=-1, doc="the run of the device clock it is for (AsapPose.run_id): the "
                    "controller starts it on that run's poses only (-1: on whichever run is current)")
    algorithm: str = F("str", default="micron", choices=ALGORITHMS, doc="the servo and beam estimate a treat "
                       "program runs with: micron (the controller's configured law) or paper (each target "
                       "approached on eq. 12, then eq. 13 from the measured tip, eq. 15 at kz = 1, the beam from "
                       "a Kalman filter on vision alone)")

    def validate(self) -> None:
        n = len(self.waypoints)
        if self.kind == "hold" and n != 1:
            raise Invalid("waypoints", f"a hold program holds one waypoint, got {n}")
        if self.kind == "trajectory":
            if n == 0:
                raise Invalid("waypoints", "a trajectory needs at least one waypoint")
            times = [w.t_s for w in self.waypoints]
            if times[0] < 0 or any(b <= a for a, b in zip(times, times[1:])):
                raise Invalid("waypoints", "waypoint times must start at >= 0 and increase strictly")
        if self.kind == "treat":
            if len(self.targets_mm) == 0:
                raise Invalid("targets_mm", "a treat program needs at least one target")
            if len(self.target_ids) != len(self.targets_mm) or \
                    len(set(self.target_ids.tolist())) != len(self.target_ids):
                raise Invalid("target_ids", "one unique id per target")
            if not 0.0 < self.threshold_um <= MAX_THRESHOLD_UM:
                raise Invalid("threshold_um", f"{self.threshold_um} is not in (0, {MAX_THRESHOLD_UM:g}]")
            if not self.d_lim_mm > 0:
                raise Invalid("d_lim_mm", f"{self.d_lim_mm} is not > 0")
            if self.mode == "manual" and not 0.0 < self.rate_hz <= MAX_RATE_HZ:
                raise Invalid("rate_hz", f"{self.rate_hz} is not in (0, {MAX_RATE_HZ:g}]")


@dataclass
class ControllerState(Message):
    """The controller's loop, decimated for monitors."""
    SCHEMA = "micron.ControllerState"
    stamp_ns: int = F("int", unit="ns")
    program_id: int = F("int")
    kind: str = F("str")
    done: bool = F("bool", doc="the program finished")
    target_index: int = F("int", doc="-1: none")
    burns_done: int = F("int")
    planned: int = F("int")
    beam_error_um: float = F("float", unit="um", doc="estimated, -1 when unknown")
    d_tip_mm: float = F("float", unit="mm", doc="tip to surface along the probe, -1 when unknown")
    armed: bool = F("bool")
    beam_mm: np.ndarray = A((3,), unit="mm", doc="estimated beam spot")
    tip_mm: np.ndarray = A((3,), unit="mm", doc="tip from the latest pose and the calibrated offset")
    axis: np.ndarray = A((3,), doc="probe axis (unit, platform to tip) from the latest pose")
    platform_p_mm: np.ndarray = A((3,), unit="mm", doc="the pose of this stamp (what tip_mm and axis came from)")
    platform_q_xyzw: np.ndarray = A((4,))
    program_start_ns: int = F("int", unit="ns", doc="device time the program started (-1: not started)")
    goal_mode: str = F("str", doc="hold, trajectory, eq12, servo, firing, done or ''")
    fault: str = F("str", doc="why the program stopped early ('' when fine)")
    refusals: dict = F("dict", doc="reason -> count since the program started")
    burnt_ids: list = F("list", item=F("int").metadata["spec"])
