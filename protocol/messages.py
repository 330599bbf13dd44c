"""One typed class per message. Field specs carry the units and docs that docs/protocol.md shows."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Invalid, Message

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
PHASES = ("idle", "calibrate", "reconstruct", "plan", "treat", "report", "done", "paused", "aborted")
DRIVER_STATES = ("unconfigured", "inactive", "active", "finalized", "disconnected", "error")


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


# ---------------------------------------------------------------- vision

@dataclass
class VisionResult(Message):
    """Beam and tip found in one frame pair, triangulated with the current calibration."""
    SCHEMA = "micron.VisionResult"
    stamp_ns: int = F("int", unit="ns", doc="the frames' trigger stamp")
    seq: int = F("int", doc="the frames' seq")
    beam_left_px: np.ndarray = A((2,), unit="px", doc="(u, v); NaN-free, zeros when invalid")
    beam_right_px: np.ndarray = A((2,), unit="px")
    beam_valid: bool = F("bool", doc="found in both images and triangulated")
    beam_reason: str = F("str", choices=BEAM_REASONS, doc="why not valid ('ok' when valid)")
    beam_mm: np.ndarray = A((3,), unit="mm", doc="triangulated beam spot, ASAP frame")
    tip_left_px: np.ndarray = A((2,), unit="px")
    tip_right_px: np.ndarray = A((2,), unit="px")
    tip_valid: bool = F("bool")
    tip_mm: np.ndarray = A((3,), unit="mm", doc="triangulated tip, ASAP frame")
    calibrated: bool = F("bool", doc="false: no calibration yet, the 3D fields are zeros")
    processing_ns: int = F("int", unit="ns", doc="time the processing took (wall clock)")


@dataclass
class Calibration(Message):
    """Camera registration and tool offset (eqs. 1-4)."""
    SCHEMA = "micron.Calibration"
    calibration_id: int = F("int")
    M_left: np.ndarray = A((3, 4), doc="left projection matrix, px from homogeneous ASAP mm")
    M_right: np.ndarray = A((3, 4))
    tip_offset_mm: np.ndarray = A((3,), unit="mm", doc="tool offset in the platform frame")
    theta_x_rad: float = F("float", unit="rad")
    theta_y_rad: float = F("float", unit="rad")
    l0_mm: float = F("float", unit="mm")
    reprojection_before_px: float = F("float", unit="px", doc="mean, nominal offset")
    reprojection_after_px: float = F("float", unit="px", doc="mean, optimised offset")
    samples: int = F("int")
    image_lag_s: float = F("float", unit="s", default=0.0, doc="how much older a frame's content is than "
                           "its stamp's ASAP pose (fitted with the offset; 0 for a calibration without it)")


@dataclass
class Surface(Message):
    """The reconstructed plane and its left-to-right homography (eqs. 5-6)."""
    SCHEMA = "micron.Surface"
    surface_id: int = F("int")
    normal: np.ndarray = A((3,), doc="unit normal, toward the microscope")
    point_mm: np.ndarray = A((3,), unit="mm", doc="a point on the plane")
    axis_u: np.ndarray = A((3,), doc="in-plane unit axis u")
    axis_v: np.ndarray = A((3,), doc="in-plane unit axis v")
    inliers: int = F("int")
    samples: int = F("int")
    rms_mm: float = F("float", unit="mm")
    H: np.ndarray = A((3, 3), doc="left px -> right px for points on the plane")


@dataclass
class VisionRequest(Message):
    """Query payload for vision/rpc: collect or compute between device stamps."""
    SCHEMA = "micron.VisionRequest"
    action: str = F("str", choices=("calibrate", "reconstruct", "load_calibration", "get"))
    start_ns: int = F("int", unit="ns")
    end_ns: int = F("int", unit="ns")
    path: str = F("str", doc="calibration file for load_calibration")


@dataclass
class VisionReply(Message):
    SCHEMA = "micron.VisionReply"
    ok: bool = F("bool")
    error: str = F("str")
    calibration: Calibration | None = F("msg", msg=Calibration, optional=True)
    surface: Surface | None = F("msg", msg=Surface, optional=True)
    report: dict = F("dict", doc="figures of the computation")


# ---------------------------------------------------------------- tracker

@dataclass
class TrackerPose(Message):
    """The eye's rigid motion since the plan was made (eq. 11), for one left frame."""
    SCHEMA = "micron.TrackerPose"
    stamp_ns: int = F("int", unit="ns")
    seq: int = F("int")
    T_3d: np.ndarray = A((4, 4), doc="ASAP mm, plan-time eye -> now")
    pose_2d: np.ndarray = A((3,), doc="(x_px, y_px, theta_rad) of the left image against the map")
    quality: float = F("float", doc="0..1 match quality")
    lost: bool = F("bool")
    healthy: bool = F("bool", doc="safe to fire on")
    processing_ns: int = F("int", unit="ns")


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


# ---------------------------------------------------------------- simulator truth (scoring and tests only)

@dataclass
class SimTruth(Message):
    """Ground truth at a camera trigger. Only scoring and tests subscribe."""
    SCHEMA = "micron.SimTruth"
    stamp_ns: int = F("int", unit="ns")
    tip_mm: np.ndarray = A((3,), unit="mm")
    beam_mm: np.ndarray = A((3,), unit="mm", doc="beam hit point on the surface")
    beam_uv_mm: np.ndarray = A((2,), unit="mm", doc="beam hit in eye/surface coordinates")
    tip_offset_mm: np.ndarray = A((3,), unit="mm")
    eye_T: np.ndarray = A((4, 4), doc="eye frame -> ASAP")
    M_left: np.ndarray = A((3, 4))
    M_right: np.ndarray = A((3, 4))


@dataclass
class SimBurn(Message):
    """The true centre of one burn."""
    SCHEMA = "micron.SimBurn"
    stamp_ns: int = F("int", unit="ns")
    burn_id: int = F("int")
    target_id: int = F("int")
    center_mm: np.ndarray = A((3,), unit="mm", doc="ASAP frame at firing")
    center_eye_mm: np.ndarray = A((3,), unit="mm", doc="in the eye's own frame (moves with the eye)")
    normal_eye: np.ndarray = A((3,), doc="surface normal there, eye frame")


@dataclass
class SimPostopRequest(Message):
    """Ask the simulator for the post-operative image of the surface (burns only)."""
    SCHEMA = "micron.SimPostopRequest"
    request_id: int = F("int")


@dataclass
class SimPostop(Message):
    """Top-down image of the surface in eye-frame (x, y), like a scanned slide."""
    SCHEMA = "micron.SimPostop"
    request_id: int = F("int")
    width_px: int = F("int", unit="px")
    height_px: int = F("int", unit="px")
    data: bytes = F("bytes", doc="bgr8 rows")
    origin_mm: np.ndarray = A((2,), unit="mm", doc="eye-frame (x, y) of pixel (0, 0)'s centre")
    mm_per_px: float = F("float", unit="mm")


@dataclass
class TargetScore(Message):
    SCHEMA = "micron.TargetScore"
    target_id: int = F("int")
    target_mm: np.ndarray = A((3,), unit="mm")
    burn_mm: np.ndarray = A((3,), unit="mm", doc="zeros when not burnt")
    burn_uv_mm: np.ndarray = A((2,), unit="mm", doc="the burn in the plan's surface coordinates (eye at plan pose)")
    burnt: bool = F("bool")
    error_um: float = F("float", unit="um", doc="-1 when not burnt")
    image_error_um: float = F("float", unit="um", doc="-1 when not found in the image")


@dataclass
class Score(Message):
    """The scoring service's verdict on a session, from truth and from the post-operative image."""
    SCHEMA = "micron.Score"
    plan_id: int = F("int")
    summary: dict = F("dict", doc="planned, burnt, mean_um, std_um, max_um")
    image_summary: dict = F("dict", doc="the same from the post-operative image")
    targets: list = F("list", item=F("msg", msg=TargetScore).metadata["spec"])
    postop_png: str = F("str", doc="path of the annotated post-operative image")


ALL_MESSAGES: tuple[type[Message], ...] = tuple(
    c for c in list(globals().values()) if isinstance(c, type) and issubclass(c, Message) and c is not Message)
REGISTRY: dict[str, type[Message]] = {c.SCHEMA: c for c in ALL_MESSAGES}
