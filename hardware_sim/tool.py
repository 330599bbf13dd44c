"""The laser probe: the true (bent) tool offset of eq. 3, and the direction its beam leaves the tip.

Both unknown to software. On the ideal rig the beam leaves along the platform-to-tip chord (what the
controller assumes); with the realism `bent_fibre` effect the shaft is an arc and the beam leaves
along its distal tangent, `arc_ratio` times the chord's own angle further from the chord.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import streams
from .geometry import minimal_rotvec, rot_x, rot_y, rotvec_to_matrix
from .params import BentFibreParams, ToolParams


def offset_eq3(theta_x_rad: float, theta_y_rad: float, l0_mm: float) -> np.ndarray:
    """Paper eq. 3: T_offset = Rx(theta_x) Ry(theta_y) [0, 0, l0] (platform frame, mm)."""
    return rot_x(theta_x_rad) @ rot_y(theta_y_rad) @ np.array([0.0, 0.0, l0_mm])


@dataclass(frozen=True)
class Tool:
    theta_x_rad: float
    theta_y_rad: float
    l0_mm: float
    offset_mm: np.ndarray          # true offset, platform frame
    nominal_offset_mm: np.ndarray  # what software assumes before calibration
    shaft_diameter_mm: float
    beam_axis: np.ndarray          # unit direction the beam leaves the tip, platform frame

    @property
    def axis(self) -> np.ndarray:
        """Unit platform-to-tip chord in the platform frame (the software's model of the beam)."""
        return self.offset_mm / self.l0_mm

    @classmethod
    def from_params(cls, p: ToolParams, seed: int, bent: BentFibreParams | None = None) -> "Tool":
        g = streams.rng(seed, "tool")
        # per-seed bend variation: a different probe (or re-mounting) each seed
        tx = math.radians(p.theta_x_deg + p.jitter_theta_deg * g.standard_normal())
        ty = math.radians(p.theta_y_deg + p.jitter_theta_deg * g.standard_normal())
        l0 = p.l0_mm + p.jitter_l0_mm * g.standard_normal()
        off = offset_eq3(tx, ty, l0)
        nominal = np.array([0.0, 0.0, p.nominal_l0_mm])
        chord = off / l0
        beam = chord
        if bent is not None and bent.enabled:
            w = minimal_rotvec(np.array([0.0, 0.0, 1.0]), chord)  # mount axis -> chord
            beam = rotvec_to_matrix(w * bent.arc_ratio) @ chord
            beam = beam / np.linalg.norm(beam)
        return cls(tx, ty, l0, off, nominal, p.shaft_diameter_mm, beam)
