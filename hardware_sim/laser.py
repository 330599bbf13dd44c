"""The treatment laser: arming, 20 ms pulses (paper: 3.0 W, 20 ms), burns and the frames they blind.

A fire request made at tick n starts its pulse at tick n+1 (like any command, applied from the next
tick) and burns the surface where the aiming beam meets it then. A frame is saturated when its
exposure window (exposure_s ending at its trigger tick, assumption) overlaps a pulse.

On the realistic rig (realism `laser`): the pulse starts `trigger_latency_ms` after the request,
the treatment beam runs `treatment_offset_um` beside the aiming beam (a fixed, seeded direction in
the platform frame, across the probe), and each burn's size and ellipticity vary.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import math

from . import streams
from .params import LaserParams, LaserRealismParams


@dataclass(frozen=True, slots=True)
class LaserEvent:
    stamp_ns: int      # pulse start (device clock)
    burn_id: int
    pulse_ns: int


@dataclass(frozen=True)
class Burn:
    burn_id: int
    stamp_ns: int
    center_mm: np.ndarray      # ASAP frame, at firing
    center_eye_mm: np.ndarray  # eye frame: moves with the eye
    center_uv_mm: np.ndarray   # surface (u, v) = eye-frame (x, y)
    normal_eye: np.ndarray     # surface normal there, eye frame


class Laser:
    def __init__(self, p: LaserParams, exposure_s: float, realism: LaserRealismParams | None = None,
                 dt_s: float = 1e-3, seed: int = 0):
        self.realism = realism if realism is not None and realism.enabled else None
        self.delay_ticks = 0
        self.treatment_offset_p_mm = np.zeros(3)
        self._g = streams.rng(seed, "laser_spots")
        if self.realism is not None:
            self.delay_ticks = int(round(self.realism.trigger_latency_ms * 1e-3 / dt_s))
            phi = streams.rng(seed, "laser_offset").uniform(0.0, 2.0 * math.pi)
            # across the probe (platform x, y; the probe runs near platform z)
            self.treatment_offset_p_mm = self.realism.treatment_offset_um * 1e-3 * np.array(
                [math.cos(phi), math.sin(phi), 0.0])
        self._countdown = 0
        self.pulse_ns = int(round(p.pulse_s * 1e9))
        self.exposure_ns = int(round(exposure_s * 1e9))
        self.spot_diameter_mm = p.spot_diameter_um * 1e-3
        self.armed = False
        self.pending: int | None = None
        self.pulse_starts_ns: list[int] = []
        self.burns: list[Burn] = []
        self._next_id = 0

    def next_spot_shape(self) -> tuple[float, float, float]:
        """(diameter mm, stretch, angle rad) of the next burn."""
        if self.realism is None:
            return self.spot_diameter_mm, 1.0, 0.0
        r = self.realism
        d = self.spot_diameter_mm * max(0.3, 1.0 + r.spot_size_cv * float(self._g.standard_normal()))
        return d, 1.0 + r.spot_ellipticity * float(self._g.uniform(0.0, 1.0)), float(self._g.uniform(0.0, math.pi))

    def due(self) -> bool:
        """Whether a pending pulse starts at this tick (after the trigger latency)."""
        if self.pending is None:
            return False
        if self._countdown > 0:
            self._countdown -= 1
            return False
        return True

    def firing(self, stamp_ns: int) -> bool:
        return bool(self.pulse_starts_ns) and self.pulse_starts_ns[-1] <= stamp_ns < self.pulse_starts_ns[-1] + self.pulse_ns

    def request(self, stamp_ns: int, tick_ns: int) -> int | None:
        """Reserve a burn id for a pulse starting next tick; None when refused."""
        if not self.armed or self.pending is not None or self.firing(stamp_ns + tick_ns):
            return None
        self.pending = self._next_id
        self._countdown = self.delay_ticks
        self._next_id += 1
        return self.pending

    def frame_saturated(self, trigger_ns: int) -> bool:
        lo = trigger_ns - self.exposure_ns
        for t0 in reversed(self.pulse_starts_ns):
            if t0 + self.pulse_ns <= lo:
                break
            if t0 <= trigger_ns:
                return True
        return False
