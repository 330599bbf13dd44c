"""What vision and the tracker publish and answer: beam and tip per frame pair, the calibration,
the surface, the eye's motion."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Message
from protocol.messages.vocab import ALGORITHMS, BEAM_REASONS


# ---------------------------------------------------------------- vision

@dataclass
class BurnSeen(Message):
    """A burn vision found in the live images after its pulse, beside where the aiming beam was."""
    SCHEMA = "micron.BurnSeen"
    target_id: int = F("int", doc="the laser event's target")
    burn_id: int = F("int", doc="the laser event's burn counter")
    shot_stamp_ns: int = F("int", unit="ns", doc="the laser event's stamp (the pulse's start)")
    burn_mm: np.ndarray = A((3,), unit="mm", doc="the burn's centre, triangulated with the current calibration")
    left_px: np.ndarray = A((2,), unit="px", doc="its centre in the left image")
    right_px: np.ndarray = A((2,), unit="px")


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
    burns: list = F("list", [], item=F("msg", msg=BurnSeen).metadata["spec"],
                    doc="burns first seen in this frame pair (services/vision/burns.py)")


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
    algorithm: str = F("str", default="micron", choices=ALGORITHMS, doc="calibrate/reconstruct: micron (this "
                       "project's refinements) or paper (fixed-z DLT then eqs. 1-4's Nelder-Mead fit; stereo "
                       "beam spots and RANSAC)")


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
