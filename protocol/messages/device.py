"""The device's messages (the driver contract): poses, frames, laser events, status, and what
the session and the controller send the device."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Invalid, Message
from protocol.messages.vocab import DEVICE_REFUSAL_REASONS, DRIVER_STATES


# ---------------------------------------------------------------- device (the driver contract)

@dataclass
class AsapPose(Message):
    """One ASAP sample: the moving platform's and the handle's pose."""
    SCHEMA = "micron.AsapPose"
    stamp_ns: int = F("int", unit="ns", doc="device clock at the sample")
    seq: int = F("int", doc="sample counter since the device started")
    platform_p_mm: np.ndarray = A((3,), unit="mm", doc="platform origin, ASAP frame")
    platform_q_xyzw: np.ndarray = A((4,), doc="platform rotation, quaternion scalar last")
    handle_p_mm: np.ndarray = A((3,), unit="mm", doc="handle origin, ASAP frame")
    handle_q_xyzw: np.ndarray = A((4,), doc="handle rotation, quaternion scalar last")
    frame_seq: int = F("int", doc="seq of the latest camera trigger at or before this sample (-1: none)")
    frame_stamp_ns: int = F("int", unit="ns", doc="stamp of that trigger")
    lockstep: bool = F("bool", doc="true in accelerated (lockstep) mode: every consumer must be deterministic by stamps")
    run_id: int = F("int", doc="the SimReset request_id that started this run of the device clock (-1: none)")
    answer: bool = F("bool", doc="true when the device waits for the controller's Goal answering this sample "
                     "(every tick in real time; every Nth in lockstep)")


@dataclass
class CameraFrame(Message):
    """One camera image. Left and right of one trigger share seq and stamp_ns."""
    SCHEMA = "micron.CameraFrame"
    stamp_ns: int = F("int", unit="ns", doc="trigger time")
    seq: int = F("int", doc="trigger counter")
    camera: str = F("str", choices=("left", "right"))
    width_px: int = F("int", unit="px")
    height_px: int = F("int", unit="px")
    encoding: str = F("str", choices=("bgr8", "jpeg", "png", "webp", "h264"),
                      doc="bgr8: raw rows of B,G,R bytes; jpeg: a JPEG file; png, webp: a lossless PNG or WebP file; "
                          "h264: one H.264 access unit (Annex B) of the camera's stream, recordings only")
    data: bytes = F("bytes", doc="the pixels")

    def image(self) -> np.ndarray:
        if self.encoding == "bgr8":
            return np.frombuffer(self.data, np.uint8).reshape(self.height_px, self.width_px, 3)
        if self.encoding == "h264":
            raise ValueError("an h264 frame decodes only within its stream: read the recording through "
                             "services.recorder.reading, which decodes it")
        import cv2
        return cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_COLOR)


@dataclass
class LaserEvent(Message):
    """The device's answer to a fire command: fired (with the pulse) or refused (with reasons)."""
    SCHEMA = "micron.LaserEvent"
    VERSION = 2
    stamp_ns: int = F("int", unit="ns")
    shot_id: int = F("int", doc="the fire command's shot id (-1: a burn no command asked for)")
    target_id: int = F("int", doc="target the command named")
    fired: bool = F("bool")
    burn_id: int = F("int", doc="burn counter, -1 when refused")
    pulse_ns: int = F("int", unit="ns", doc="pulse duration")
    refusals: list = F("list", item=F("str").metadata["spec"], doc="reasons when refused")
    check_error_um: float = F("float", unit="um", doc="in-plane distance from the device's own beam (its ASAP "
                              "pose, the session's calibration and plane) to the target; -1 when not computed")


@dataclass
class DeviceStatus(Message):
    """The driver's lifecycle state, the device's flags and its laser safety: both arming channels, the
    reason the laser is not armed, and every refused shot counted by reason."""
    SCHEMA = "micron.DeviceStatus"
    VERSION = 2
    stamp_ns: int = F("int", unit="ns")
    driver: str = F("str", doc="driver name (sim, replay, micron)")
    state: str = F("str", choices=DRIVER_STATES)
    enabled: bool = F("bool", doc="manipulator servo on")
    laser_armed: bool = F("bool")
    saturated: bool = F("bool", doc="the tip goal was clipped at the workspace's edge")
    clock: str = F("str", choices=("realtime", "accelerated", "external"))
    scenario: str = F("str", doc="sim scenario name, '' for real hardware")
    seed: int = F("int")
    detail: str = F("str", doc="human-readable note (e.g. 'not connected')")
    reset_id: int = F("int", doc="request_id of the last SimReset applied (-1: none), so a caller knows "
                      "the status it reads is the new world's")
    permitted: bool = F("bool", False, doc="the session's permit is held and current")
    arm_requested: bool = F("bool", False, doc="the controller's arm request is current")
    operator_enable: bool = F("bool", False, doc="the operator's enable is held and current")
    disarm_reason: str = F("str", "", doc="why the laser is not armed ('' when armed)")
    plan_id: int = F("int", -1, doc="the plan the device checks shots against (-1: none)")
    shots_fired: int = F("int", 0, doc="shots the device passed to the laser in this run")
    refusals: dict = F("dict", {}, doc="refusal reason -> shots refused for it in this run")


@dataclass
class Goal(Message):
    """Tip goal and RCM for the manipulator; in lockstep also the controller's answer to a sample.

    Its stamp must answer a sample the device published; commands counts the other commands the
    controller sent with it (not negative)."""
    SCHEMA = "micron.Goal"
    stamp_ns: int = F("int", unit="ns", doc="stamp of the AsapPose this answers")
    tip_mm: np.ndarray = A((3,), unit="mm")
    rcm_mm: np.ndarray = A((3,), unit="mm")
    offset_mm: np.ndarray = A((3,), unit="mm", doc="tool offset the controller assumes (platform frame)")
    hold: bool = F("bool", doc="true: no new goal, keep the last one (answer only)")
    commands: int = F("int", doc="other device commands (fire, enable, operator) sent stamped with this tick: in "
                      "lockstep the device takes the answer once it holds all of them (keys travel apart)")

    def validate(self) -> None:
        if self.commands < 0:
            raise Invalid("commands", f"{self.commands} is negative")


@dataclass
class LaserFire(Message):
    """A fire request: the controller's decision. The device re-checks it from its own state (arming,
    the stamp against its clock, the shot id, the plan, its own beam from its own pose) and refuses
    it on any doubt; the controller's view travels only as beam_error_um, for monitors."""
    SCHEMA = "micron.LaserFire"
    VERSION = 2
    stamp_ns: int = F("int", unit="ns", doc="the pose tick the decision answers (device clock)")
    shot_id: int = F("int", doc="increases with every fire command of a run (a repeat is refused)")
    target_id: int = F("int", doc="the planned target it aims at")
    beam_error_um: float = F("float", unit="um", doc="the controller's estimate (not used by the device)")

    def validate(self) -> None:
        if self.shot_id < 0:
            raise Invalid("shot_id", f"{self.shot_id} is negative")


@dataclass
class DeviceEnable(Message):
    """The manipulator's servo enable (the controller's). Arming the laser is not here: see ArmRequest
    and SessionPermit."""
    SCHEMA = "micron.DeviceEnable"
    VERSION = 2
    stamp_ns: int = F("int", unit="ns")
    enabled: bool = F("bool")


@dataclass
class ArmRequest(Message):
    """The controller's channel of arming: a lease the device holds for 50 ms of device time, so the
    controller renews it (every 20 ms) while it wants the laser armed. Released by armed=false."""
    SCHEMA = "micron.ArmRequest"
    stamp_ns: int = F("int", unit="ns", doc="the pose tick it answers")
    armed: bool = F("bool")
    program_id: int = F("int", doc="the treat program it arms for")


@dataclass
class SessionPermit(Message):
    """The session's channel of arming and the operator's enable, renewed within 500 ms of device time.

    A grant lapses when not renewed, and is withdrawn by permitted=false; a lapsed or withdrawn grant
    never comes back (its later renewals are refused): arming again takes a new grant_id. The
    device starts with no grant, and a reset or a restart forgets it."""
    SCHEMA = "micron.SessionPermit"
    stamp_ns: int = F("int", unit="ns", doc="latest device stamp the orchestrator saw")
    grant_id: int = F("int", doc="one per decision to permit (treat, resume)")
    permitted: bool = F("bool")
    operator_enable: bool = F("bool", doc="the operator's enable (a held foot switch): live, lapses with the grant")
    reason: str = F("str", doc="why (for the log)")


@dataclass
class OperatorTargets(Message):
    """Targets shown to the operator (for the manual trials; the sim's operator aims at them)."""
    SCHEMA = "micron.OperatorTargets"
    stamp_ns: int = F("int", unit="ns")
    targets_mm: np.ndarray = A((None, 3), unit="mm")


@dataclass
class SimReset(Message):
    """Rebuild the simulated world for a scenario and seed (simulator only)."""
    SCHEMA = "micron.SimReset"
    scenario: str = F("str")
    seed: int = F("int")
    clock: str = F("str", choices=("realtime", "accelerated"))
    request_id: int = F("int")
    fidelity: str = F("str", default="ideal", doc="the simulated rig's fidelity: realistic, ideal, or a "
                      "profile with effects switched off (realistic-<effect>-...)")
