"""The laser probe: the true (bent) tool offset of eq. 3, and the direction its beam leaves the tip.

Both unknown to software. On the ideal rig the beam leaves along the platform-to-tip chord (what the
controller assumes); with the realism `bent_fibre` effect the shaft is an arc and the beam leaves
along its distal tangent, `arc_ratio` times the chord's own angle further from the chord. With the
`tool_flex` effect the probe also bends, as a cantilever from its mount, under its own weight and the
mount's acceleration (`ToolFlex`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import streams
from .geometry import minimal_rotvec, rot_x, rot_y, rotvec_to_matrix
from .params import BentFibreParams, ToolFlexParams, ToolParams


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


# gravity in the world (ASAP) frame, mm/s^2: its z is vertical, the slide level beneath the microscope
GRAVITY_MM_S2 = np.array([0.0, 0.0, -9810.0])


class ToolFlex:
    """The probe as a uniform cantilever clamped at the tool mount, loaded across its axis by its own
    weight and by the mount's acceleration (the hand's and the platform's motion reach it only that
    way in open sky: nothing but the mount touches it). Quasi-static: a uniform load q bends the free
    end by q L^4 / 8EI and turns it by q L^3 / 6EI, so the tip moves and the beam leaves it turned.
    Valid below the probe's first bending mode, so the load is low-passed there (which also keeps the
    second difference of the mount's 1 kHz positions from ringing). The mount's angular acceleration
    is left out (it loads the probe far less than the linear one at these motions)."""

    def __init__(self, p: ToolFlexParams, length_mm: float, dt_s: float):
        # N/mm of load per mm/s^2 of acceleration: kg/mm x m/s^2
        q_per_acc = p.linear_density_g_per_mm * 1e-3 * 1e-3
        self.tip_per_acc_mm = q_per_acc * length_mm ** 4 / (8.0 * p.flexural_rigidity_n_mm2)
        self.slope_per_acc = q_per_acc * length_mm ** 3 / (6.0 * p.flexural_rigidity_n_mm2)
        self.dt_s = dt_s
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * p.load_cutoff_hz * dt_s)
        self._p1: np.ndarray | None = None     # the mount's last two positions
        self._p2: np.ndarray | None = None
        self.load_mm_s2 = GRAVITY_MM_S2.copy()  # the filtered apparent gravity the probe carries

    def restart(self) -> None:
        """Forget the mount's past positions (the world's start is no motion: the first tick's pose does
        not follow the initial one)."""
        self._p1 = self._p2 = None

    def step(self, mount_mm: np.ndarray) -> None:
        """Advance one tick with the mount's new position (world mm)."""
        acc = np.zeros(3)
        if self._p2 is not None:
            acc = (mount_mm - 2.0 * self._p1 + self._p2) / (self.dt_s * self.dt_s)
        self._p2, self._p1 = self._p1, np.array(mount_mm, float)
        # in the mount's accelerating frame the probe carries gravity minus the mount's acceleration
        self.load_mm_s2 = self.load_mm_s2 + self._alpha * (GRAVITY_MM_S2 - acc - self.load_mm_s2)

    def bend(self, axis: np.ndarray, beam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the tip's displacement in mm, the beam's new direction) for a probe along unit `axis`."""
        a = self.load_mm_s2
        across = a - float(a @ axis) * axis    # the tube carries its axial load without bending
        turned = beam + self.slope_per_acc * across
        return self.tip_per_acc_mm * across, turned / np.linalg.norm(turned)
