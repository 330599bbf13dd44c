"""Simulator truth and the scores made from it: only scoring and tests read these."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.codec import A, F, Message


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
    photo_width_px: int = F("int", 0, unit="px")
    photo_height_px: int = F("int", 0, unit="px")
    photo_data: bytes = F("bytes", b"", doc="the left camera's photograph of the surface, probe withdrawn: bgr8 "
                                           "rows, not registered to anything (scoring registers it)")
    photo_burn_ids: list = F("list", [], item=F("int").metadata["spec"], doc="the burns photo_burn_px shows")
    photo_burn_px: np.ndarray | None = F("array", None, shape=(None, 2), dtype="float64", optional=True, unit="px",
                                         doc="where the photograph shows each burn's true centre (left camera, "
                                             "distorted as the photograph): the photograph's error without the "
                                             "burn detector's")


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
    photo_summary: dict = F("dict", {}, doc="the same from the post-operative photograph, registered to the plan "
                                            "through the software's own camera matrix and plane")
