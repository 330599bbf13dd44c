"""The rig's messages as ROS 2 topics with CRTK names, in metres (ROS's unit), on one clock.

`Ros2Mapper.map(rel, msg, wall_ns)` takes one decoded message of the rig (its key below the
namespace) and returns the ROS messages it makes: the recording export and the live `ros2` service
both call it, so a bag and the live graph carry the same topics, types and frames.

Header stamps: the device clock (integer ns from 0 at each simulator reset) rebased once onto the
wall clock of the first pose, so stamps keep the device's spacing (an accelerated session plays back
at its physical speed) and every topic, TF included, shares one timeline. When the device clock
restarts (a new run) the base moves on so that time never goes back. Messages that carry no device
stamp (calibration, surface, plan, scores, states) are stamped at the latest device time seen.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m
from services.scene import images
from services.ros2 import types as t
from services.scene.scene import CAMERAS, WORLD, Scene, camera_frame

MM = 1e-3
IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])
TARGET_DIAMETER_MM = 0.10
BURN_DIAMETER_MM = 0.15
SURFACE_SIZE_MM = 8.0          # the drawn square of the plane: the paper's pattern spans 6 mm


@dataclass(frozen=True)
class RosMessage:
    topic: str
    type: str            # pkg/msg/Type
    msg: Any             # a rosbags message object
    stamp_ns: int        # header stamp (also the MCAP log time in the export)


def topics(prefix: str) -> dict[str, tuple[str, str]]:
    """Every topic the mapping publishes: name -> (ROS type, what it carries)."""
    p = prefix
    out = {
        f"{p}/platform/measured_cp": (t.POSE, "platform pose measured by ASAP (CRTK measured_cp)"),
        f"{p}/handle/measured_cp": (t.POSE, "handle pose measured by ASAP"),
        f"{p}/tip/measured_cp": (t.POSE, "tip pose: platform pose and the calibrated tool offset"),
        f"{p}/tip/setpoint_cp": (t.POSE, "the controller's tip goal, z along RCM to tip (CRTK setpoint_cp)"),
        f"{p}/operating_state": (t.OPERATING_STATE, "CRTK operating state (DISABLED/ENABLED/PAUSED/FAULT, is_busy)"),
        "/tf": (t.TF, "asap -> handle -> platform -> tip"),
        "/tf_static": (t.TF, "asap -> camera_left_optical, camera_right_optical, surface"),
        f"{p}/scene/markers": (t.MARKERS, "surface, targets, burns coloured by error, probe ray"),
        f"{p}/vision/beam": (t.POINT, "triangulated aiming-beam spot"),
        f"{p}/vision/tip": (t.POINT, "triangulated tool tip"),
        f"{p}/controller/state": (t.CONTROLLER_STATE, "the controller's loop"),
        f"{p}/laser/event": (t.LASER_EVENT, "each fire command's outcome"),
        f"{p}/scoring/burns": (t.BURN_SCORE, "each target's score after the session"),
        f"{p}/session/state": (t.SESSION_STATE, "the session's phase and progress"),
    }
    for side in CAMERAS:
        out[f"{p}/camera/{side}/image/compressed"] = (t.IMAGE, f"{side} camera, JPEG")
        out[f"{p}/camera/{side}/camera_info"] = (t.CAMERA_INFO, f"{side} camera intrinsics from the calibration")
    return out


def ros_prefix(namespace: str) -> str:
    return "/" + namespace.strip("/")


class Clock:
    """Device stamps onto one monotonic timeline (see the module's doc)."""

    def __init__(self) -> None:
        self.base: int | None = None
        self.last: int | None = None

    def stamp(self, device_ns: int, wall_ns: int, driving: bool = False) -> int:
        if self.base is None or (driving and self.base + device_ns < self.last - 1_000_000_000):
            self.base = max(wall_ns, self.last or 0) - device_ns
        out = self.base + int(device_ns)
        self.last = out if self.last is None else max(self.last, out)
        return out

    def now(self, wall_ns: int) -> int:
        return self.last if self.last is not None else wall_ns


def _q_z_along(d: np.ndarray) -> np.ndarray:
    """A rotation taking +z onto the unit vector d (any roll about d)."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    rot, _ = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])
    return rot.as_quat()


class Ros2Mapper:
    """The rig's messages in, ROS messages out (pure: no transport)."""

    def __init__(self, namespace: str = "micron/rig0", jpeg_quality: int = 85, pose_period_ns: int = 0,
                 image_period_ns: int = 0):
        self.prefix = ros_prefix(namespace)
        self.scene = Scene()
        self.clock = Clock()
        self.jpeg_quality = jpeg_quality
        self.pose_period_ns, self.image_period_ns = pose_period_ns, image_period_ns
        self._last_pose_ns = -1 << 62
        self._last_goal_ns = -1 << 62
        self._last_image_ns: dict[str, int] = {}
        self._last_op: tuple | None = None

    # ------------------------------------------------------------ entry point

    def map(self, rel: str, msg, wall_ns: int) -> list[RosMessage]:
        changed = self.scene.update(rel, msg)
        out: list[RosMessage] = []
        if isinstance(msg, m.AsapPose):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns, driving=True)
            if self._due(ns, self._last_pose_ns, self.pose_period_ns):
                self._last_pose_ns = ns
                out += self._poses(ns)
        elif isinstance(msg, m.CameraFrame):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns)
            last = self._last_image_ns.get(msg.camera, -1 << 62)
            if self._due(ns, last, self.image_period_ns):
                self._last_image_ns[msg.camera] = ns
                out += self._image(msg, ns)
        elif isinstance(msg, m.Goal):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns)
            if not msg.hold and self._due(ns, self._last_goal_ns, self.pose_period_ns):
                self._last_goal_ns = ns
                d = np.asarray(msg.tip_mm, float) - np.asarray(msg.rcm_mm, float)
                q = _q_z_along(d) if np.linalg.norm(d) > 1e-9 else IDENTITY_Q
                out.append(self._msg("tip/setpoint_cp", t.POSE, t.pose_stamped(ns, WORLD, np.asarray(msg.tip_mm) * MM, q), ns))
        elif isinstance(msg, m.VisionResult):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns)
            if msg.calibrated and msg.beam_valid:
                out.append(self._msg("vision/beam", t.POINT, t.point_stamped(ns, WORLD, np.asarray(msg.beam_mm) * MM), ns))
            if msg.calibrated and msg.tip_valid:
                out.append(self._msg("vision/tip", t.POINT, t.point_stamped(ns, WORLD, np.asarray(msg.tip_mm) * MM), ns))
        elif isinstance(msg, m.ControllerState):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns)
            out.append(self._msg("controller/state", t.CONTROLLER_STATE, self._controller(msg, ns), ns))
            out += self._markers(ns, {"probe"})
        elif isinstance(msg, m.LaserEvent):
            ns = self.clock.stamp(msg.stamp_ns, wall_ns)
            ev = t.cls(t.LASER_EVENT)(header=t.header(ns, WORLD), target_id=msg.target_id, fired=msg.fired,
                                      burn_id=msg.burn_id, pulse_ns=msg.pulse_ns, refusals=list(msg.refusals))
            out.append(self._msg("laser/event", t.LASER_EVENT, ev, ns))
            out += self._markers(ns, changed)
        elif isinstance(msg, m.Calibration):
            ns = self.clock.now(wall_ns)
            out += self._static(ns)
        elif isinstance(msg, m.Surface):
            ns = self.clock.now(wall_ns)
            out += self._static(ns) + self._markers(ns, {"surface"})
        elif isinstance(msg, m.Plan):
            ns = self.clock.now(wall_ns)
            out += self._markers(ns, {"plan", "burns"})
        elif isinstance(msg, m.Score):
            ns = self.clock.now(wall_ns)
            for ts in msg.targets:
                bs = t.cls(t.BURN_SCORE)(header=t.header(ns, WORLD), target_id=ts.target_id, burnt=ts.burnt,
                                         target=t.point(np.asarray(ts.target_mm) * MM),
                                         burn=t.point(np.asarray(ts.burn_mm) * MM),
                                         error_um=float(ts.error_um), image_error_um=float(ts.image_error_um))
                out.append(self._msg("scoring/burns", t.BURN_SCORE, bs, ns))
            out += self._markers(ns, {"burns"})
        elif isinstance(msg, m.SessionState):
            ns = self.clock.now(wall_ns)
            ss = t.cls(t.SESSION_STATE)(header=t.header(ns, ""), phase=msg.phase, scenario=msg.scenario,
                                        seed=msg.seed, threshold_um=float(msg.threshold_um), planned=msg.planned,
                                        burnt=msg.burnt, running_mean_um=float(msg.running_mean_um),
                                        detail=msg.detail)
            out.append(self._msg("session/state", t.SESSION_STATE, ss, ns))
            out += self.operating_state(ns, force=False)
        elif isinstance(msg, m.DeviceStatus):
            out += self.operating_state(self.clock.now(wall_ns), force=False)   # on change (the service repeats it)
        return out

    # ------------------------------------------------------------ pieces

    @staticmethod
    def _due(ns: int, last: int, period_ns: int) -> bool:
        """At most one per period, with a little slack (5 %, at most 1 ms): 30 Hz frames stamped to the ns
        pass a 15 fps cap every other frame, not every third; 1 kHz poses a 100 Hz cap every tenth."""
        return period_ns <= 0 or ns - last >= period_ns - min(period_ns // 20, 1_000_000)

    def _msg(self, rel_topic: str, typ: str, msg, ns: int) -> RosMessage:
        topic = rel_topic if rel_topic.startswith("/") else f"{self.prefix}/{rel_topic}"
        return RosMessage(topic, typ, msg, ns)

    def _poses(self, ns: int) -> list[RosMessage]:
        s, p = self.scene, self.scene.pose
        tip = s.tip_mm()
        ph_p, ph_q = s.platform_in_handle()
        tf = t.tf_message([
            t.transform_stamped(ns, WORLD, "handle", np.asarray(p.handle_p_mm) * MM, p.handle_q_xyzw),
            t.transform_stamped(ns, "handle", "platform", ph_p * MM, ph_q),
            t.transform_stamped(ns, "platform", "tip", s.offset_mm * MM, IDENTITY_Q),
        ])
        return [
            self._msg("platform/measured_cp", t.POSE, t.pose_stamped(ns, WORLD, np.asarray(p.platform_p_mm) * MM, p.platform_q_xyzw), ns),
            self._msg("handle/measured_cp", t.POSE, t.pose_stamped(ns, WORLD, np.asarray(p.handle_p_mm) * MM, p.handle_q_xyzw), ns),
            self._msg("tip/measured_cp", t.POSE, t.pose_stamped(ns, WORLD, tip * MM, p.platform_q_xyzw), ns),
            self._msg("/tf", t.TF, tf, ns),
        ]

    def camera_info(self, side: str, ns: int):
        cam = self.scene.cameras[side]
        w, h = self.scene.image_size.get(side, (800, 600))
        P = np.hstack([cam.K, np.zeros((3, 1))])
        return t.cls(t.CAMERA_INFO)(
            header=t.header(ns, camera_frame(side)), height=int(h), width=int(w), distortion_model="plumb_bob",
            d=np.zeros(5), k=cam.K.reshape(-1).astype(float), r=np.eye(3).reshape(-1), p=P.reshape(-1).astype(float),
            binning_x=0, binning_y=0,
            roi=t.cls("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    def _image(self, frame: m.CameraFrame, ns: int) -> list[RosMessage]:
        data = images.frame_jpeg(frame, quality=self.jpeg_quality)
        img = t.cls(t.IMAGE)(header=t.header(ns, camera_frame(frame.camera)), format="jpeg",
                             data=np.frombuffer(data, np.uint8))
        out = [self._msg(f"camera/{frame.camera}/image/compressed", t.IMAGE, img, ns)]
        if frame.camera in self.scene.cameras:
            out.append(self._msg(f"camera/{frame.camera}/camera_info", t.CAMERA_INFO, self.camera_info(frame.camera, ns), ns))
        return out

    def static_transforms(self, ns: int) -> list:
        s = self.scene
        out = [t.transform_stamped(ns, WORLD, camera_frame(side), cam.C_mm * MM, cam.q_xyzw)
               for side, cam in s.cameras.items()]
        if s.surface is not None:
            out.append(t.transform_stamped(ns, WORLD, "surface", np.asarray(s.surface.point_mm) * MM,
                                           s.surface_q_xyzw()))
        return out

    def _static(self, ns: int) -> list[RosMessage]:
        tfs = self.static_transforms(ns)
        return [self._msg("/tf_static", t.TF, t.tf_message(tfs), ns)] if tfs else []

    def _controller(self, c: m.ControllerState, ns: int):
        return t.cls(t.CONTROLLER_STATE)(
            header=t.header(ns, WORLD), program_id=c.program_id, kind=c.kind, goal_mode=c.goal_mode, done=c.done,
            target_index=c.target_index, burns_done=c.burns_done, planned=c.planned,
            beam_error_um=float(c.beam_error_um), d_tip_mm=float(c.d_tip_mm), armed=c.armed,
            beam=t.point(np.asarray(c.beam_mm) * MM), tip=t.point(np.asarray(c.tip_mm) * MM), fault=c.fault)

    def markers(self, ns: int, what: set[str]) -> list:
        """The Marker objects of the parts named in `what` (surface, plan/targets, burns, probe)."""
        s, out = self.scene, []
        Mk = t.cls("visualization_msgs/msg/Marker")
        if "surface" in what and s.surface is not None:
            side = SURFACE_SIZE_MM * MM
            out.append(t.marker(ns, "surface", "surface", 0, Mk.CUBE, scale_m=(side, side, 1e-5),
                                rgba=(0.8, 0.8, 0.75, 0.5)))
        if "plan" in what and s.plan is not None:
            pts = [np.asarray(tg.p_mm) * MM for tg in s.plan.targets]
            d = TARGET_DIAMETER_MM * MM
            out.append(t.marker(ns, WORLD, "targets", 0, Mk.SPHERE_LIST, scale_m=(d, d, d),
                                rgba=(0.2, 0.6, 1.0, 1.0), points_m=pts))
        if "burns" in what:
            burns = sorted(s.burns.values(), key=lambda b: b.target_id)
            d = BURN_DIAMETER_MM * MM
            out.append(t.marker(ns, WORLD, "burns", 0, Mk.SPHERE_LIST, scale_m=(d, d, d),
                                points_m=[b.p_mm * MM for b in burns],
                                colors=[t.color(*s.burn_rgba(b.error_um)) for b in burns]))
        if "probe" in what:
            ray = s.ray_mm()
            if ray is not None:
                out.append(t.marker(ns, WORLD, "probe_ray", 0, Mk.LINE_STRIP, scale_m=(0.02 * MM, 0, 0),
                                    rgba=(1.0, 0.1, 0.1, 0.9), points_m=[ray[0] * MM, ray[1] * MM]))
        return out

    def _markers(self, ns: int, what: set[str]) -> list[RosMessage]:
        mk = self.markers(ns, what)
        return [self._msg("scene/markers", t.MARKERS, t.cls(t.MARKERS)(markers=mk), ns)] if mk else []

    def operating_state(self, ns: int, force: bool = True) -> list[RosMessage]:
        st = self.scene.operating_state()
        if not force and st == self._last_op:
            return []
        self._last_op = st
        state, homed, busy = st
        msg = t.cls(t.OPERATING_STATE)(header=t.header(ns, ""), state=state, is_homed=homed, is_busy=busy)
        return [self._msg("operating_state", t.OPERATING_STATE, msg, ns)]
