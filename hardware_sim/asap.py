"""ASAP optical tracker: platform and handle poses at 1 kHz with measurement noise.

FIGURES: under 10 um RMS noise (paper). Position noise is per axis; the rotation is perturbed by a
small random rotation (assumption). Noise is drawn in blocks from its own stream. On the realistic
rig (realism effects, each switchable): the noise is coloured (AR(1), same RMS), positions carry a
smooth systematic field error (one sinusoid per axis over the workspace, seeded direction and
phase), and a sample describes the poses `latency_ms` before its stamp.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from . import streams
from .geometry import quat_from_matrix
from .hand import BLOCK_TICKS
from .params import AsapParams, RealismParams


@dataclass(frozen=True, slots=True)
class AsapSample:
    stamp_ns: int
    platform_p_mm: np.ndarray
    platform_q_xyzw: np.ndarray
    handle_p_mm: np.ndarray
    handle_q_xyzw: np.ndarray


class Asap:
    def __init__(self, p: AsapParams, seed: int, realism: RealismParams | None = None, dt_s: float = 1e-3):
        self.p = p
        self._g = streams.rng(seed, "asap")
        self._k = BLOCK_TICKS
        self._block: tuple[np.ndarray, ...] = ()
        self._ar = None
        self._field = None
        self._lag = 0
        if realism is not None:
            if realism.asap_coloured_noise.enabled:
                a = float(np.exp(-dt_s / realism.asap_coloured_noise.corr_time_s))
                self._ar = (a, float(np.sqrt(1.0 - a * a)), np.zeros((4, 3)))
            fe = realism.asap_field_error
            if fe.enabled:
                g = streams.rng(seed, "asap_field")
                k = g.standard_normal((3, 3))
                k /= np.linalg.norm(k, axis=1, keepdims=True)
                self._field = (fe.amplitude_um * 1e-3, 2.0 * np.pi / fe.wavelength_mm * k,
                               g.uniform(0.0, 2.0 * np.pi, 3))
            if realism.asap_latency.enabled:
                self._lag = int(round(realism.asap_latency.latency_ms * 1e-3 / dt_s))
        self._hist: list = []

    def field_error_mm(self, p_mm: np.ndarray) -> np.ndarray:
        """The systematic position error at a true position (zero on the ideal rig)."""
        if self._field is None:
            return np.zeros(3)
        amp, k, phase = self._field
        return amp * np.sin(k @ p_mm + phase)

    def _refill(self) -> None:
        n = BLOCK_TICKS
        s_p = self.p.pos_noise_rms_um * 1e-3
        s_r = self.p.rot_noise_rms_mrad * 1e-3
        g = self._g
        w = [g.standard_normal((n, 3)) for _ in range(4)]
        if self._ar is not None:  # AR(1): x_k = a x_{k-1} + sqrt(1 - a^2) w_k keeps unit variance
            from scipy.signal import lfilter
            a, b, state = self._ar
            for i in range(4):
                w[i], zf = lfilter([b], [1.0, -a], w[i], axis=0, zi=(a * state[i])[None, :])
                state[i] = w[i][-1]
        self._block = (s_p * w[0], s_r * w[1], s_p * w[2], s_r * w[3])
        self._Rp = Rotation.from_rotvec(self._block[1]).as_matrix()
        self._Rh = Rotation.from_rotvec(self._block[3]).as_matrix()
        self._k = 0

    def measure(self, stamp_ns: int, R_p: np.ndarray, p_p: np.ndarray, R_h: np.ndarray, p_h: np.ndarray) -> AsapSample:
        if self._lag:
            self._hist.append((R_p, p_p, R_h, p_h))
            if len(self._hist) > self._lag + 1:
                del self._hist[0]
            R_p, p_p, R_h, p_h = self._hist[0]
        if self._field is not None:
            p_p = p_p + self.field_error_mm(p_p)
            p_h = p_h + self.field_error_mm(p_h)
        if self._k >= BLOCK_TICKS:
            self._refill()
        k = self._k
        self._k += 1
        n_pp, _, n_hp, _ = self._block
        return AsapSample(stamp_ns,
                          p_p + n_pp[k], quat_from_matrix(self._Rp[k] @ R_p),
                          p_h + n_hp[k], quat_from_matrix(self._Rh[k] @ R_h))

