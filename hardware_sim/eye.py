"""The treated surface: a tilted paper-slide plane, or the inner wall of a rotating eye phantom.

Each surface has an eye frame that carries the texture, the vessels and the burns: a world point is
`X_w = R_we @ X_e + t_we`. Surface coordinates `(u, v)` are the eye-frame `(x, y)`: the plane is
`z_e = 0`; the sphere's bottom (at rest) is the eye-frame origin, its centre `(0, 0, radius)`, and a
point of its lower half is `(u, v, radius - sqrt(radius^2 - u^2 - v^2))` (an orthographic
parametrisation: what the microscope sees top-down at rest, and what the post-operative image shows).

Eye motion (assumption, FIGURES has no figure): rotation about a pivot fixed in the eye (the sphere's
centre; the plane's origin) by a slow drift (two sinusoids per axis) plus quick minimum-jerk moves at
random intervals, all seeded.

On the realistic rig (realism `cockle`) the paper slide is cockled: its eye-frame height is
z_e = h(u, v), two seeded sinusoidal waves, each of half `amplitude_um` (so at most `amplitude_um` off),, not the plane the
software fits. Rays meet it by a fixed-point iteration on the height (its slope is a few
hundredths, so three steps reach well under a nanometre); its normal is taken as the plane's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import streams
from .geometry import rotvec_to_matrix, unit
from .params import CockleParams, EyeMotionParams, EyeParams


def min_jerk(tau: float) -> float:
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


class EyeMotion:
    """Rotation vector of the eye about its pivot as a function of time (rad, eye-rest frame)."""

    def __init__(self, p: EyeMotionParams, seed: int):
        self.p = p
        self.enabled = p.enabled
        g = streams.rng(seed, "eye_motion")
        lo, hi = p.drift_period_range_s
        self._periods = g.uniform(lo, hi, size=(3, 2))
        self._phases = g.uniform(0.0, 2.0 * math.pi, size=(3, 2))
        self._amp = np.radians(np.asarray(p.drift_amp_deg))[:, None] * np.array([0.6, 0.4])[None, :]
        self._g = streams.rng(seed, "eye_saccades")
        # saccade schedule, grown lazily: start times and the (rx, ry) offsets they end at
        self._starts: list[float] = []
        self._ends: list[np.ndarray] = [np.zeros(2)]
        self._next_start = float(self._g.uniform(*p.saccade_interval_range_s))

    def _grow(self, t_s: float) -> None:
        p = self.p
        bound = math.radians(p.saccade_bound_deg)
        while self._next_start <= t_s:
            prev = self._ends[-1]
            new = None
            for _ in range(64):
                a = math.radians(self._g.uniform(*p.saccade_amp_range_deg))
                phi = self._g.uniform(0.0, 2.0 * math.pi)
                cand = prev + a * np.array([math.cos(phi), math.sin(phi)])
                if float(np.hypot(*cand)) <= bound:
                    new = cand
                    break
            if new is None:  # boxed in at the bound: jump back toward rest
                new = prev * 0.3
            self._starts.append(self._next_start)
            self._ends.append(new)
            self._next_start += float(self._g.uniform(*p.saccade_interval_range_s))

    def rotvec(self, t_s: float) -> np.ndarray:
        if not self.enabled:
            return np.zeros(3)
        w = (self._amp * np.sin(2.0 * math.pi * t_s / self._periods + self._phases)).sum(axis=1)
        self._grow(t_s)
        if self._starts:
            i = int(np.searchsorted(self._starts, t_s, side="right"))  # saccades started by t
            if i > 0:
                a, b = self._ends[i - 1], self._ends[i]
                k = min_jerk((t_s - self._starts[i - 1]) / self.p.saccade_duration_s)
                w[:2] += a + (b - a) * k
        return w


@dataclass(frozen=True)
class EyePose:
    R_we: np.ndarray
    t_we: np.ndarray

    @property
    def T(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_we
        T[:3, 3] = self.t_we
        return T

    def to_world(self, X_e: np.ndarray) -> np.ndarray:
        return np.asarray(X_e) @ self.R_we.T + self.t_we

    def to_eye(self, X_w: np.ndarray) -> np.ndarray:
        return (np.asarray(X_w) - self.t_we) @ self.R_we


class Eye:
    """Plane (`kind='plane'`) or sphere (`kind='sphere'`) surface with its motion."""

    def __init__(self, p: EyeParams, seed: int, cockle: CockleParams | None = None):
        self.p = p
        self.kind = p.kind
        self._cockle = None
        if cockle is not None and cockle.enabled and p.kind == "plane":
            g = streams.rng(seed, "cockle")
            ang = g.uniform(0.0, 2.0 * math.pi, 2)
            k = np.stack([np.cos(ang), np.sin(ang)], axis=1) * (2.0 * math.pi / np.asarray(cockle.wavelength_mm))[:, None]
            self._cockle = (cockle.amplitude_um * 1e-3, k, g.uniform(0.0, 2.0 * math.pi, 2))
        self.radius_mm = p.sphere_radius_mm
        origin = np.asarray(p.origin_mm, dtype=np.float64)
        if self.kind == "plane":
            az = math.radians(p.tilt_axis_azimuth_deg)
            axis = np.array([math.cos(az), math.sin(az), 0.0])
            self.R_rest = rotvec_to_matrix(axis * math.radians(p.tilt_deg))
            self.pivot_e = np.zeros(3)
        else:
            self.R_rest = np.eye(3)
            self.pivot_e = np.array([0.0, 0.0, self.radius_mm])  # the sphere's centre
        self.origin_w = origin
        self.pivot_w = self.R_rest @ self.pivot_e + origin
        self.motion = EyeMotion(p.motion, seed)
        self._cache_t: float | None = None
        self._cache_pose: EyePose | None = None

    @property
    def centre_w(self) -> np.ndarray | None:
        """World centre of the sphere (fixed: the eye rotates about it), None for a plane."""
        return self.pivot_w.copy() if self.kind == "sphere" else None

    @property
    def rest_pose(self) -> EyePose:
        return EyePose(self.R_rest, self.pivot_w - self.R_rest @ self.pivot_e)

    def pose(self, t_s: float) -> EyePose:
        if self._cache_t == t_s and self._cache_pose is not None:
            return self._cache_pose
        R = self.R_rest if not self.motion.enabled else rotvec_to_matrix(self.motion.rotvec(t_s)) @ self.R_rest
        pose = EyePose(R, self.pivot_w - R @ self.pivot_e)
        self._cache_t, self._cache_pose = t_s, pose
        return pose

    # --- surface in the eye frame -----------------------------------------------------------------

    @property
    def has_height(self) -> bool:
        return self._cockle is not None

    def height_mm(self, uv: np.ndarray) -> np.ndarray:
        """The slide's height off its plane at surface (u, v) (zero unless cockled)."""
        uv = np.asarray(uv, dtype=np.float64)
        if self._cockle is None:
            return np.zeros(uv.shape[:-1])
        amp, k, ph = self._cockle
        return 0.5 * amp * np.sin(uv @ k.T + ph).sum(axis=-1)

    def uv_to_eye(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64)
        if self.kind == "plane":
            z = self.height_mm(uv)
        else:
            r = self.radius_mm
            z = r - np.sqrt(r * r - (uv ** 2).sum(axis=-1))
        return np.concatenate([uv, z[..., None]], axis=-1)

    def normal_eye(self, X_e: np.ndarray) -> np.ndarray:
        """Unit surface normal toward the viewer (plane +z; sphere inward, toward its centre)."""
        if self.kind == "plane":
            return np.array([0.0, 0.0, 1.0])
        return unit(self.pivot_e - np.asarray(X_e, float))

    def intersect_eye(self, o_e: np.ndarray, d_e: np.ndarray) -> np.ndarray | None:
        """First point where a ray (eye frame, unit direction) meets the surface's treated side."""
        if self.kind == "plane":
            if abs(d_e[2]) < 1e-12:
                return None
            s = -o_e[2] / d_e[2]
            if self._cockle is not None:
                for _ in range(3):
                    X = o_e + s * d_e
                    s = (float(self.height_mm(X[:2])) - o_e[2]) / d_e[2]
        else:
            oc = o_e - self.pivot_e
            b = float(oc @ d_e)
            disc = b * b - (float(oc @ oc) - self.radius_mm ** 2)
            if disc < 0.0:
                return None
            s = -b + math.sqrt(disc)  # the far wall: the probe is inside, the camera looks into the cup
        if s < 0.0:
            return None
        X = o_e + s * d_e
        if self.kind == "sphere" and X[2] > self.radius_mm:
            return None  # upper half: the opening / the sclerotomy side, not the treated retina
        return X

    def intersect(self, origin_w: np.ndarray, dir_w: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(world point, eye point) where a world ray meets the surface at time t, or None."""
        pose = self.pose(t_s)
        o_e = pose.R_we.T @ (origin_w - pose.t_we)
        d_e = pose.R_we.T @ dir_w
        X_e = self.intersect_eye(o_e, d_e)
        if X_e is None:
            return None
        return pose.R_we @ X_e + pose.t_we, X_e

    def rest_point_below(self, xy_w: np.ndarray) -> np.ndarray:
        """World surface point at rest straight below world (x, y) (the rig's aim point)."""
        o = np.array([xy_w[0], xy_w[1], 100.0])
        d = np.array([0.0, 0.0, -1.0])
        rest = self.rest_pose
        R, t = rest.R_we, rest.t_we
        X_e = self.intersect_eye(R.T @ (o - t), R.T @ d)
        if X_e is None:
            raise ValueError("aim point is off the surface")
        return R @ X_e + t

    def describe(self, t_s: float) -> dict:
        pose = self.pose(t_s)
        if self.kind == "plane":
            return {"kind": "plane", "point_mm": pose.t_we.copy(), "normal": pose.R_we[:, 2].copy()}
        return {"kind": "sphere", "centre_mm": self.pivot_w.copy(), "radius_mm": self.radius_mm}


__all__ = ["Eye", "EyeMotion", "EyePose", "min_jerk"]
