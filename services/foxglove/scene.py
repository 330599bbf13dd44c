"""The rig's 3D scene in Foxglove's own schemas (pure: no server): `foxglove.FrameTransforms` for the
frames asap -> handle -> platform -> tip, the cameras and the surface; `foxglove.SceneUpdate` for the
surface, the targets, the burns coloured by error (green at 0, red at the threshold) and the probe's
ray; `foxglove.CameraCalibration` per camera, on the frame the CompressedImage channels name, so an
image panel overlays the 3D scene. The same frames and burns as the ROS 2 mapping
(services/scene/scene.py); metres, as there. The live bridge and `micron export --foxglove` both use
it; messages are stamped with the caller's time (the receive or log time the images use too).
"""
from __future__ import annotations

import numpy as np
from foxglove import messages as fm

from protocol import messages as m
from services.scene.scene import CAMERAS, WORLD, Scene

MM = 1e-3
TARGET_DIAMETER_MM = 0.10
BURN_DIAMETER_MM = 0.15
SURFACE_SIZE_MM = 8.0
# The scene's inputs: the keys a 3D view needs (no truth; scoring's result gives the scored burns).
INPUT_KEYS = ("device/asap/pose", "device/laser/event", "vision/calibration",
              "vision/surface", "controller/state", "session/plan", "session/state", "scoring/result")


def camera_frame(side: str) -> str:
    return f"camera_{side}"       # the frame_id the CompressedImage channels carry


def topics(ns: str) -> dict[str, type]:
    out = {f"{ns}/3d/transforms": fm.FrameTransforms, f"{ns}/3d/scene": fm.SceneUpdate}
    for side in CAMERAS:
        out[f"{ns}/camera/{side}/calibration"] = fm.CameraCalibration
    return out


def _ts(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=int(ns // 1_000_000_000), nsec=int(ns % 1_000_000_000))


def _v(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _p(p) -> fm.Point3:
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _q(q) -> fm.Quaternion:
    return fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def _pose(p=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=_v(p), orientation=_q(q))


def _rgba(c) -> fm.Color:
    return fm.Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))


class FoxgloveScene:
    """Rig messages in, (topic, Foxglove message) out."""

    def __init__(self, ns: str, pose_period_ns: int = 10_000_000):
        self.ns = ns
        self.scene = Scene()
        self.pose_period_ns = pose_period_ns
        self._last_pose_ns = -1 << 62

    def feed(self, rel: str, msg, t_ns: int) -> list[tuple[str, object]]:
        changed = self.scene.update(rel, msg)
        out: list[tuple[str, object]] = []
        if "pose" in changed and t_ns - self._last_pose_ns >= self.pose_period_ns:
            self._last_pose_ns = t_ns
            out.append((f"{self.ns}/3d/transforms", self.moving_transforms(t_ns)))
        if changed & {"calibration", "surface"}:
            out.append((f"{self.ns}/3d/transforms", self.static_transforms(t_ns)))
        if "calibration" in changed:
            out += self.calibrations(t_ns)
        if "image" in changed and isinstance(msg, m.CameraFrame) and msg.camera in self.scene.cameras:
            out.append((f"{self.ns}/camera/{msg.camera}/calibration", self.calibration(msg.camera, t_ns)))
        parts = set()
        if "surface" in changed:
            parts.add("surface")
        if "plan" in changed:
            parts |= {"targets", "burns"}
        if "burns" in changed:
            parts.add("burns")
        if "probe" in changed:
            parts.add("probe")
        if parts:
            update = self.scene_update(t_ns, parts)
            if update is not None:
                out.append((f"{self.ns}/3d/scene", update))
        return out

    # ------------------------------------------------------------ messages

    def _tf(self, t_ns: int, parent: str, child: str, p_m, q) -> fm.FrameTransform:
        return fm.FrameTransform(timestamp=_ts(t_ns), parent_frame_id=parent, child_frame_id=child,
                                 translation=_v(p_m), rotation=_q(q))

    def moving_transforms(self, t_ns: int) -> fm.FrameTransforms:
        s, p = self.scene, self.scene.pose
        ph_p, ph_q = s.platform_in_handle()
        return fm.FrameTransforms(transforms=[
            self._tf(t_ns, WORLD, "handle", np.asarray(p.handle_p_mm) * MM, p.handle_q_xyzw),
            self._tf(t_ns, "handle", "platform", ph_p * MM, ph_q),
            self._tf(t_ns, "platform", "tip", s.offset_mm * MM, (0.0, 0.0, 0.0, 1.0)),
        ])

    def static_transforms(self, t_ns: int) -> fm.FrameTransforms:
        s = self.scene
        out = [self._tf(t_ns, WORLD, camera_frame(side), cam.C_mm * MM, cam.q_xyzw) for side, cam in s.cameras.items()]
        if s.surface is not None:
            out.append(self._tf(t_ns, WORLD, "surface", np.asarray(s.surface.point_mm) * MM, s.surface_q_xyzw()))
        return fm.FrameTransforms(transforms=out)

    def calibrations(self, t_ns: int) -> list[tuple[str, object]]:
        return [(f"{self.ns}/camera/{side}/calibration", self.calibration(side, t_ns)) for side in self.scene.cameras]

    def latched(self, t_ns: int) -> list[tuple[str, object]]:
        """What a viewer that joins late needs again: static frames, calibrations, surface, targets, burns."""
        out = []
        if self.scene.cameras or self.scene.surface is not None:
            out.append((f"{self.ns}/3d/transforms", self.static_transforms(t_ns)))
        out += self.calibrations(t_ns)
        update = self.scene_update(t_ns, {"surface", "targets", "burns"})
        if update is not None:
            out.append((f"{self.ns}/3d/scene", update))
        return out

    def calibration(self, side: str, t_ns: int) -> fm.CameraCalibration:
        cam = self.scene.cameras[side]
        w, h = self.scene.image_size.get(side, (800, 600))
        P = np.hstack([cam.K, np.zeros((3, 1))])
        return fm.CameraCalibration(timestamp=_ts(t_ns), frame_id=camera_frame(side), width=int(w), height=int(h),
                                    distortion_model="plumb_bob", D=[0.0] * 5, K=[float(x) for x in cam.K.ravel()],
                                    R=[float(x) for x in np.eye(3).ravel()], P=[float(x) for x in P.ravel()])

    def scene_update(self, t_ns: int, parts: set[str]) -> fm.SceneUpdate | None:
        """The entities of `parts` (surface, targets, burns, probe); None when there is none to show."""
        s, ents = self.scene, []
        ts = _ts(t_ns)
        if "surface" in parts and s.surface is not None:
            side = SURFACE_SIZE_MM * MM
            ents.append(fm.SceneEntity(timestamp=ts, frame_id="surface", id="surface", frame_locked=True, cubes=[
                fm.CubePrimitive(pose=_pose(), size=_v((side, side, 1e-5)), color=_rgba((0.8, 0.8, 0.75, 0.5)))]))
        if "targets" in parts and s.plan is not None:
            d = TARGET_DIAMETER_MM * MM
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=WORLD, id="targets", spheres=[
                fm.SpherePrimitive(pose=_pose(np.asarray(tg.p_mm) * MM), size=_v((d, d, d)),
                                   color=_rgba((0.2, 0.6, 1.0, 1.0))) for tg in s.plan.targets]))
        if "burns" in parts:
            d = BURN_DIAMETER_MM * MM
            ents.append(fm.SceneEntity(timestamp=ts, frame_id=WORLD, id="burns", spheres=[
                fm.SpherePrimitive(pose=_pose(b.p_mm * MM), size=_v((d, d, d)), color=_rgba(s.burn_rgba(b.error_um)))
                for b in sorted(s.burns.values(), key=lambda b: b.target_id)],
                metadata=[fm.KeyValuePair(key=f"target {b.target_id}", value=f"{b.error_um:.1f} um")
                          for b in sorted(s.burns.values(), key=lambda b: b.target_id)]))
        if "probe" in parts:
            ray = s.ray_mm()
            if ray is not None:
                ents.append(fm.SceneEntity(timestamp=ts, frame_id=WORLD, id="probe_ray", lines=[
                    fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=2.0,
                                     scale_invariant=True, points=[_p(ray[0] * MM), _p(ray[1] * MM)],
                                     color=_rgba((1.0, 0.1, 0.1, 0.9)))]))
        return fm.SceneUpdate(entities=ents) if ents else None
