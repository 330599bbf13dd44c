"""The rig's state as a 3D scene: frames, cameras, surface, targets, burns and the probe's ray.

A pure core fed the rig's decoded messages in the order they came (recorded or live); the ROS 2
mapping (services/ros2/mapping.py) and the Foxglove scene (services/foxglove/scene.py) both read it,
so both tools show the same frames and the same burns. Everything here is millimetres in the ASAP
frame, as on the wire; the tools' adapters convert to metres.

Frames: `asap` (the tracker's, the world), `handle` and `platform` (as ASAP measures them), `tip`
(the platform moved by the calibrated tool offset: rotation of the platform, so its +z is the
probe's axis; the nominal 54 mm before a calibration), `surface` (the reconstructed plane: x = u,
y = v, z = the normal toward the microscope) and `camera_left_optical` / `camera_right_optical`
(OpenCV/ROS optical frames, z along the view, x right, y down), decomposed from the calibration's
3x4 projection matrices.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m
from protocol.rig import NOMINAL_TIP_OFFSET_MM

NOMINAL_OFFSET_MM = np.array(NOMINAL_TIP_OFFSET_MM)
WORLD = "asap"
CAMERAS = ("left", "right")


def camera_frame(side: str) -> str:
    return f"camera_{side}_optical"


@dataclass(frozen=True)
class PinholeCamera:
    """A projection matrix as intrinsics and a pose: M ~ K [R | -R C]."""
    K: np.ndarray          # 3x3, K[2,2] = 1
    R: np.ndarray          # world -> camera
    C_mm: np.ndarray       # centre in the world

    @classmethod
    def from_projection(cls, M: np.ndarray) -> "PinholeCamera":
        M = np.asarray(M, float)
        if np.linalg.det(M[:, :3]) < 0:   # M's scale is free, its sign too: pick the one with R proper
            M = -M
        K, R, C_h = cv2.decomposeProjectionMatrix(M)[:3]
        # RQ leaves the sign of each axis free: keep K's diagonal positive, R a proper rotation
        S = np.diag(np.sign(np.diag(K)))
        K, R = K @ S, S @ R
        if np.linalg.det(R) < 0:
            R = -R
        C = (C_h[:3, 0] / C_h[3, 0])
        return cls(K=K / K[2, 2], R=R, C_mm=C)

    @property
    def q_xyzw(self) -> np.ndarray:
        """The camera frame's rotation in the world (camera -> world)."""
        return Rotation.from_matrix(self.R.T).as_quat()

    def project(self, X_mm: np.ndarray) -> np.ndarray:
        Xc = (np.asarray(X_mm, float) - self.C_mm) @ self.R.T
        uv = Xc @ self.K.T
        return uv[..., :2] / uv[..., 2:3]


@dataclass
class Burn:
    target_id: int
    burn_id: int
    stamp_ns: int
    p_mm: np.ndarray
    error_um: float        # the controller's estimate at firing, replaced by scoring's when it comes
    scored: bool = False


@dataclass
class Scene:
    """The latest of everything a 3D view shows."""
    pose: m.AsapPose | None = None
    offset_mm: np.ndarray = field(default_factory=lambda: NOMINAL_OFFSET_MM.copy())
    calibrated: bool = False
    cameras: dict[str, PinholeCamera] = field(default_factory=dict)
    surface: m.Surface | None = None
    plan: m.Plan | None = None
    threshold_um: float = 100.0
    controller: m.ControllerState | None = None
    burns: dict[int, Burn] = field(default_factory=dict)        # by target id
    goal: m.Goal | None = None
    device: m.DeviceStatus | None = None
    session: m.SessionState | None = None
    image_size: dict[str, tuple[int, int]] = field(default_factory=dict)   # side -> (width, height)

    def update(self, rel: str, msg) -> set[str]:
        """Take one message (its key below the namespace); returns what changed:
        some of pose, calibration, surface, plan, burns, probe, goal, state, image."""
        if isinstance(msg, m.AsapPose):
            self.pose = msg
            return {"pose"}
        if isinstance(msg, m.Calibration):
            self.offset_mm = np.array(msg.tip_offset_mm, float)   # a copy: SciPy's apply wants writable arrays
            self.cameras = {"left": PinholeCamera.from_projection(msg.M_left),
                            "right": PinholeCamera.from_projection(msg.M_right)}
            self.calibrated = True
            return {"calibration"}
        if isinstance(msg, m.Surface):
            self.surface = msg
            return {"surface"}
        if isinstance(msg, m.Plan):
            self.plan, self.threshold_um = msg, float(msg.threshold_um) or self.threshold_um
            self.burns = {}
            return {"plan", "burns"}
        if isinstance(msg, m.ControllerState):
            self.controller = msg
            return {"probe"}
        if isinstance(msg, m.LaserEvent):
            c = self.controller
            if msg.fired and c is not None:
                # where the controller aimed at firing: the rig's own knowledge of the burn
                self.burns[msg.target_id] = Burn(msg.target_id, msg.burn_id, msg.stamp_ns,
                                                 np.asarray(c.beam_mm, float), float(c.beam_error_um))
                return {"burns"}
            return set()
        if isinstance(msg, m.Score):
            for t in msg.targets:
                if t.burnt:
                    old = self.burns.get(t.target_id)
                    self.burns[t.target_id] = Burn(t.target_id, old.burn_id if old else -1,
                                                   old.stamp_ns if old else 0, np.asarray(t.burn_mm, float),
                                                   float(t.error_um), scored=True)
            return {"burns"}
        if isinstance(msg, m.Goal):
            self.goal = msg
            return {"goal"}
        if isinstance(msg, m.DeviceStatus):
            self.device = msg
            return {"state"}
        if isinstance(msg, m.SessionState):
            self.session = msg
            if msg.threshold_um > 0:
                self.threshold_um = float(msg.threshold_um)
            return {"state"}
        if isinstance(msg, m.CameraFrame):
            self.image_size[msg.camera] = (msg.width_px, msg.height_px)
            return {"image"}
        return set()

    # ------------------------------------------------------------ derived geometry (mm, ASAP frame)

    def platform_in_handle(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_mm, q_xyzw) of the platform in the handle's frame."""
        p = self.pose
        Rh = Rotation.from_quat(p.handle_q_xyzw)
        Rp = Rotation.from_quat(p.platform_q_xyzw)
        return Rh.inv().apply(np.array(p.platform_p_mm, float) - p.handle_p_mm), (Rh.inv() * Rp).as_quat()

    def tip_mm(self) -> np.ndarray:
        p = self.pose
        return np.asarray(p.platform_p_mm) + Rotation.from_quat(p.platform_q_xyzw).apply(self.offset_mm)

    def axis(self) -> np.ndarray:
        """Unit probe axis (platform to tip) in the world."""
        d = Rotation.from_quat(self.pose.platform_q_xyzw).apply(self.offset_mm)
        return d / np.linalg.norm(d)

    def ray_mm(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The probe's ray from the tip to where it meets the surface (None without a pose or plane)."""
        if self.pose is None or self.surface is None:
            return None
        tip, d = self.tip_mm(), self.axis()
        n, p0 = np.asarray(self.surface.normal, float), np.asarray(self.surface.point_mm, float)
        den = float(n @ d)
        if abs(den) < 1e-9:
            return None
        s = float(n @ (p0 - tip)) / den
        return (tip, tip + s * d) if s > 0 else None

    def surface_q_xyzw(self) -> np.ndarray:
        s = self.surface
        R = np.column_stack([s.axis_u, s.axis_v, s.normal]).astype(float)
        U, _, Vt = np.linalg.svd(R)      # the axes as sent are unit and orthogonal to float precision
        return Rotation.from_matrix(U @ Vt).as_quat()

    def burn_rgba(self, error_um: float) -> tuple[float, float, float, float]:
        """Green at zero error, red at the threshold and beyond."""
        t = min(max(error_um, 0.0) / max(self.threshold_um, 1e-9), 1.0)
        return (t, 1.0 - t, 0.0, 1.0)

    def operating_state(self) -> tuple[str, bool, bool]:
        """CRTK (state, is_homed, is_busy) from the device's status and the session's phase."""
        d, s = self.device, self.session
        if d is None or d.state in ("error", "disconnected", "finalized"):
            state = "FAULT" if d is not None and d.state in ("error", "disconnected") else "DISABLED"
        elif s is not None and s.phase == "paused":
            state = "PAUSED"
        else:
            state = "ENABLED" if (d.state == "active" and d.enabled) else "DISABLED"
        busy = s is not None and s.phase in ("calibrate", "reconstruct", "plan", "treat")
        homed = self.calibrated       # the tool and cameras registered to the tracker: positions mean something
        return state, homed, busy and state == "ENABLED"
