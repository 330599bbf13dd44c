"""Key expressions, built from a namespace (default `micron/rig0`), and what flows on each.

`KEYS` is the single table: the codec validates by it, the recorder names MCAP channels by it and
docs/protocol.md is generated from it. Keys under `device/` are the driver contract.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from protocol import messages as m

DEFAULT_NAMESPACE = "micron/rig0"
SERVICES = ("hardware_sim", "vision", "tracker", "controller", "orchestrator", "recorder", "scoring")


@dataclass(frozen=True)
class KeySpec:
    rel: str                 # key below the namespace; `*` stands for a service name
    msg: type
    publisher: str
    subscribers: str
    rate: str
    doc: str
    kind: str = "pub"        # pub, query (a queryable), liveliness


KEYS: tuple[KeySpec, ...] = (
    KeySpec("device/asap/pose", m.AsapPose, "device", "controller, vision, tracker, recorder", "1 kHz",
            "platform and handle poses"),
    KeySpec("device/camera/left", m.CameraFrame, "device", "vision, tracker, recorder", "30 Hz",
            "left camera image"),
    KeySpec("device/camera/right", m.CameraFrame, "device", "vision, recorder", "30 Hz",
            "right camera image"),
    KeySpec("device/laser/event", m.LaserEvent, "device", "controller, orchestrator, recorder", "per fire",
            "a fire command's outcome"),
    KeySpec("device/status", m.DeviceStatus, "device", "orchestrator, monitors", "10 Hz",
            "driver state and flags"),
    KeySpec("device/cmd/goal", m.Goal, "controller", "device", "1 kHz",
            "tip goal and RCM; the controller's lockstep answer"),
    KeySpec("device/cmd/laser", m.LaserFire, "controller", "device", "per fire",
            "fire request with the interlock's conditions"),
    KeySpec("device/cmd/enable", m.DeviceEnable, "orchestrator, controller", "device", "on change",
            "servo enable and laser arming"),
    KeySpec("device/cmd/operator", m.OperatorTargets, "orchestrator", "device", "per plan",
            "targets shown to the operator (manual trials)"),
    KeySpec("sim/cmd/reset", m.SimReset, "orchestrator", "simulator", "per session",
            "rebuild the simulated world"),
    KeySpec("vision/result", m.VisionResult, "vision", "controller, orchestrator, recorder", "30 Hz",
            "beam and tip per frame pair"),
    KeySpec("vision/calibration", m.Calibration, "vision", "controller, tracker, recorder", "on change",
            "camera matrices and tool offset (also answered on vision/rpc 'get')"),
    KeySpec("vision/surface", m.Surface, "vision", "controller, tracker, orchestrator, recorder", "on change",
            "reconstructed plane and homography"),
    KeySpec("vision/rpc", m.VisionRequest, "orchestrator (query)", "vision (queryable)", "on demand",
            "calibrate / reconstruct / load / get; the reply is a VisionReply", kind="query"),
    KeySpec("tracker/pose", m.TrackerPose, "tracker", "controller, recorder", "30 Hz",
            "eye motion since the plan"),
    KeySpec("controller/cmd", m.ControllerProgram, "orchestrator", "controller", "per phase",
            "the program to run next"),
    KeySpec("controller/state", m.ControllerState, "controller", "orchestrator, monitors, recorder", "50 Hz",
            "loop state, refusal counts"),
    KeySpec("session/cmd", m.SessionCommand, "user, monitors, CLI", "orchestrator", "on demand",
            "start, pause, resume, abort"),
    KeySpec("session/state", m.SessionState, "orchestrator", "monitors, CLI, recorder", "on change + 2 Hz",
            "phase and progress"),
    KeySpec("session/progress", m.SessionProgress, "orchestrator", "CLI, monitors, recorder", "2 Hz",
            "the current activity: samples, spots or burns done of planned"),
    KeySpec("session/plan", m.Plan, "orchestrator", "controller, monitors, recorder", "per plan",
            "targets and zones"),
    KeySpec("*/heartbeat", m.Heartbeat, "every service", "launcher, monitors", "1 Hz", "liveness"),
    KeySpec("*/status", m.ServiceStatus, "every service", "monitors", "1 Hz", "rejection counters"),
    KeySpec("sim/truth/state", m.SimTruth, "simulator", "scoring and tests ONLY", "30 Hz",
            "ground truth at each camera trigger"),
    KeySpec("sim/truth/burn", m.SimBurn, "simulator", "scoring and tests ONLY", "per burn",
            "true centre of each burn"),
    KeySpec("sim/cmd/postop", m.SimPostopRequest, "scoring", "simulator", "per session",
            "ask for the post-operative image"),
    KeySpec("sim/truth/postop", m.SimPostop, "simulator", "scoring ONLY", "per request",
            "post-operative image of the surface, burns only"),
    KeySpec("scoring/result", m.Score, "scoring", "orchestrator, monitors, CLI", "per session",
            "errors from truth and from the post-operative image"),
    KeySpec("lockstep/*", m.Heartbeat, "controller, vision, tracker", "device", "liveliness token",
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
