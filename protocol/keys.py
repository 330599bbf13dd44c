"""Key expressions, built from a namespace (default `micron/rig0`), and what flows on each.

`KEYS` is the single table of what each key carries: the codec validates by it, the recorder names MCAP
channels by it and docs/protocol.md is generated from it. Who publishes and who subscribes each key is
the graph's to say (configs/services.yaml, read by protocol.graph), not this table's.
Keys under `device/` are the driver contract.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from protocol import messages as m

DEFAULT_NAMESPACE = "micron/rig0"


@dataclass(frozen=True)
class KeySpec:
    rel: str                 # key below the namespace; `*` stands for a service name
    msg: type
    rate: str
    doc: str
    kind: str = "pub"        # pub, query (a queryable), liveliness


KEYS: tuple[KeySpec, ...] = (
    KeySpec("device/asap/pose", m.AsapPose, "1 kHz",
            "platform and handle poses"),
    KeySpec("device/camera/left", m.CameraFrame, "30 Hz",
            "left camera image"),
    KeySpec("device/camera/right", m.CameraFrame, "30 Hz",
            "right camera image"),
    KeySpec("device/laser/event", m.LaserEvent, "per fire",
            "a fire command's outcome"),
    KeySpec("device/status", m.DeviceStatus, "10 Hz",
            "driver state and flags"),
    KeySpec("device/cmd/goal", m.Goal, "1 kHz",
            "tip goal and RCM; the controller's lockstep answer"),
    KeySpec("device/cmd/laser", m.LaserFire, "per fire",
            "fire request (shot id, target id, stamp): the device re-checks it from its own state"),
    KeySpec("device/cmd/enable", m.DeviceEnable, "on change",
            "the manipulator's servo enable"),
    KeySpec("device/cmd/arm", m.ArmRequest, "50 Hz while treating",
            "the controller's arming channel: a 50 ms lease in device time"),
    KeySpec("device/cmd/permit", m.SessionPermit, "10 Hz while treating",
            "the session's arming channel and the operator's enable: a 500 ms lease in device time"),
    KeySpec("device/cmd/plan", m.DevicePlan, "per plan",
            "calibration, plane, targets and zones the device checks every shot against"),
    KeySpec("device/cmd/operator", m.OperatorTargets, "per plan",
            "targets shown to the operator (manual trials)"),
    KeySpec("sim/cmd/reset", m.SimReset, "per session",
            "rebuild the simulated world"),
    KeySpec("vision/result", m.VisionResult, "30 Hz",
            "beam and tip per frame pair"),
    KeySpec("vision/calibration", m.Calibration, "on change",
            "camera matrices and tool offset (also answered on vision/rpc 'get')"),
    KeySpec("vision/surface", m.Surface, "on change",
            "reconstructed plane and homography"),
    KeySpec("vision/rpc", m.VisionRequest, "on demand",
            "calibrate / reconstruct / load / get; the reply is a VisionReply", kind="query"),
    KeySpec("tracker/pose", m.TrackerPose, "30 Hz",
            "eye motion since the plan"),
    KeySpec("controller/cmd", m.ControllerProgram, "per phase",
            "the program to run next"),
    KeySpec("controller/state", m.ControllerState, "50 Hz",
            "loop state, refusal counts"),
    KeySpec("session/cmd", m.SessionCommand, "on demand",
            "start, pause, resume, abort"),
    KeySpec("session/state", m.SessionState, "on change + 2 Hz",
            "phase and progress"),
    KeySpec("session/progress", m.SessionProgress, "2 Hz",
            "the current activity: samples, spots or burns done of planned"),
    KeySpec("session/plan", m.Plan, "per plan",
            "targets and zones"),
    KeySpec("*/heartbeat", m.Heartbeat, "1 Hz", "liveness"),
    KeySpec("*/status", m.ServiceStatus, "1 Hz", "rejection counters"),
    KeySpec("sim/truth/state", m.SimTruth, "30 Hz",
            "ground truth at each camera trigger"),
    KeySpec("sim/truth/burn", m.SimBurn, "per burn",
            "true centre of each burn"),
    KeySpec("sim/cmd/postop", m.SimPostopRequest, "per session",
            "ask for the post-operative image"),
    KeySpec("sim/truth/postop", m.SimPostop, "per request",
            "post-operative image of the surface, burns only"),
    KeySpec("scoring/result", m.Score, "per session",
            "errors from truth and from the post-operative image"),
    KeySpec("alive/*", m.Heartbeat, "liveliness token",
            "the service's process and link are up (liveliness, no payload; gone at once when either dies)",
            kind="liveliness"),
    KeySpec("lockstep/*", m.Heartbeat, "liveliness token",
            "presence of a lockstep participant (liveliness, no payload)", kind="liveliness"),
)

TRUTH_PREFIX = "sim/truth"


def namespace() -> str:
    return os.environ.get("MICRON_NAMESPACE", DEFAULT_NAMESPACE).strip("/")


def key(rel: str, ns: str | None = None) -> str:
    return f"{ns or namespace()}/{rel}"


def spec_for(full_or_rel: str, ns: str | None = None) -> KeySpec | None:
    """The spec of a key (absolute or relative); `*` matches one chunk."""
    prefix = (ns or namespace()) + "/"
    rel = full_or_rel[len(prefix):] if full_or_rel.startswith(prefix) else full_or_rel
    parts = rel.split("/")
    for s in KEYS:
        sp = s.rel.split("/")
        if len(sp) == len(parts) and all(a == "*" or a == b for a, b in zip(sp, parts)):
            return s
    return None


def is_truth(full_or_rel: str, ns: str | None = None) -> bool:
    prefix = (ns or namespace()) + "/"
    rel = full_or_rel[len(prefix):] if full_or_rel.startswith(prefix) else full_or_rel
    return rel.startswith(TRUTH_PREFIX) or rel in ("sim/**", "**", "sim/*") or rel.startswith("sim/truth")
