"""Beam and tip in both images of a pair: `StereoDetector` keeps the previous detections as
search hints, and triangulates.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from services.geometry.camera import camera_centre_mm, triangulate
from services.vision.beam import BeamDetection, BeamParams, detect_beam
from services.vision.coarse import CoarseFrame
from services.vision.tip import TipDetection, TipParams, detect_tip, end_aspect_for_axis, tool_axis_from_images

@dataclass
class PairDetection:
    beam_left: BeamDetection
    beam_right: BeamDetection
    tip_left: TipDetection
    tip_right: TipDetection
    beam_mm: np.ndarray | None     # triangulated when both beams are valid and cameras are known
    tip_mm: np.ndarray | None

    @property
    def beam_valid(self) -> bool:
        return self.beam_left.valid and self.beam_right.valid

    @property
    def beam_reason(self) -> str:
        """'ok', or the first image's reason for failing (left before right)."""
        for b in (self.beam_left, self.beam_right):
            if not b.valid:
                return b.reason
        return "ok"

    @property
    def tip_valid(self) -> bool:
        return self.tip_left.valid and self.tip_right.valid


class StereoDetector:
    """Beam and tip in both images of a pair, searched near the previous detections first."""

    def __init__(self, M_left: np.ndarray | None = None, M_right: np.ndarray | None = None,
                 beam_params: BeamParams | None = None, tip_params: TipParams | None = None):
        self.M_left, self.M_right = M_left, M_right
        self._centres = [None if M is None else camera_centre_mm(M) for M in (M_left, M_right)]
        self.beam_params = beam_params or BeamParams()
        self.tip_params = tip_params or TipParams()
        self.reset()

    def reset(self) -> None:
        """Forget the previous detections (search whole frames next time)."""
        self._beam_hint: list = [None, None]
        self._tip_hint: list = [None, None]
        self._tip_mm: np.ndarray | None = None
        self._axis_3d: np.ndarray | None = None

    def _one(self, image: np.ndarray, side: int, tip_params: TipParams) -> tuple[BeamDetection, TipDetection]:
        frame = CoarseFrame(image)
        if self._beam_hint[side] is not None:
            beam = detect_beam(image, self._beam_hint[side], self.beam_params, frame)
            if beam.reason in ("not_found", "low_contrast"):
                # It may have moved out of the window: search the whole frame; a dim beam on a
                # burn at the hint is reported only if nothing better turns up.
                full = detect_beam(image, None, self.beam_params, frame)
                beam = full if (full.valid or beam.reason == "not_found") else beam
        else:
            beam = detect_beam(image, None, self.beam_params, frame)
        # Keep the hint while the beam is dim (on a burn) or the frame is blinded by the pulse
        # that makes the burn, so the frames after it can say "low_contrast" too.
        if beam.valid or beam.reason == "low_contrast":
            self._beam_hint[side] = beam.uv_px
        elif beam.reason != "saturated":
            self._beam_hint[side] = None
        tip = detect_tip(image, self._tip_hint[side], tip_params, frame)
        if tip.reason != "saturated":
            self._tip_hint[side] = tip if tip.valid else None
        return beam, tip

    def _tip_params(self, side: int, tool_axis: np.ndarray | None) -> TipParams:
        """The end cap's aspect for this camera, from the probe's 3D axis when it is known."""
        axis = tool_axis if tool_axis is not None else self._axis_3d
        if axis is None:
            return self.tip_params
        M = self.M_left if side == 0 else self.M_right
        if M is not None and self._tip_mm is not None:
            k = end_aspect_for_axis(axis, self._centres[side], self._tip_mm)
        else:
            k = end_aspect_for_axis(axis)
        return replace(self.tip_params, end_aspect=k)

    def process(self, left_bgr: np.ndarray, right_bgr: np.ndarray,
                tool_axis: np.ndarray | None = None) -> PairDetection:
        """Detect in both images and triangulate. tool_axis: the probe's 3D direction if known
        (e.g. R @ offset / |offset| from ASAP); otherwise the previous pair's estimate is used."""
        bl, tl = self._one(left_bgr, 0, self._tip_params(0, tool_axis))
        br, tr = self._one(right_bgr, 1, self._tip_params(1, tool_axis))
        beam_mm = tip_mm = None
        if self.M_left is not None and self.M_right is not None:
            if bl.valid and br.valid:
                beam_mm = triangulate(self.M_left, self.M_right, bl.uv_px, br.uv_px)[0]
            if tl.valid and tr.valid:
                tip_mm = triangulate(self.M_left, self.M_right, tl.uv_px, tr.uv_px)[0]
                self._tip_mm = tip_mm
                self._axis_3d = tool_axis_from_images(self.M_left, self.M_right, tl, tr)
        return PairDetection(bl, br, tl, tr, beam_mm, tip_mm)
