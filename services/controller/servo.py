"""Visual-servoing geometry of the paper's section II.D (eqs. 12-15) and the beam predicted from a pose.

Everything is in the ASAP frame, millimetres (docs/conventions.md): the tip is ``p + R @ offset`` and the
aiming beam leaves the tip along ``d = R @ offset / |offset|``; its spot is where that ray meets the plane.
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

# Below this, a direction is treated as parallel to the plane (no usable intersection).
_PARALLEL_EPS = 1e-9


class NoIntersection(ValueError):
    """The probe's ray runs parallel to the plane, so it has no point on it."""


def unit(v) -> np.ndarray:
    """v / |v|; raises ValueError for a zero vector instead of returning NaNs."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-15:
        raise ValueError(f"cannot normalise vector {v!r} (norm {n})")
    return v / n


def project_onto_plane(v, normal) -> np.ndarray:
    """The component of vector v lying in the plane with unit normal `normal`."""
    v = np.asarray(v, dtype=float)
    n = unit(normal)
    return v - float(v @ n) * n


@dataclass(frozen=True)
class Plane:
    """The reconstructed surface: a unit normal and a point on it (ASAP mm)."""

    normal: np.ndarray
    point_mm: np.ndarray

    @classmethod
    def make(cls, normal, point_mm) -> "Plane":
        return cls(unit(normal), np.asarray(point_mm, dtype=float).reshape(3).copy())

    def transformed(self, T_4x4) -> "Plane":
        """The plane moved by a rigid transform (the eye's motion since the plan)."""
        T = np.asarray(T_4x4, dtype=float)
        return Plane.make(T[:3, :3] @ self.normal, T[:3, :3] @ self.point_mm + T[:3, 3])

    def in_plane(self, v) -> np.ndarray:
        return project_onto_plane(v, self.normal)


def as_plane(plane) -> Plane:
    """Accept a Plane or a (normal, point_mm) pair."""
    if isinstance(plane, Plane):
        return plane
    normal, point_mm = plane
    return Plane.make(normal, point_mm)


def goal_from_target(target_mm, rcm_mm, d_lim_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12: the tip goal d_lim above the target on the line towards the RCM.

    Returns (goal_mm, n_tool) with n_tool = unit(rcm - target), pointing from the surface up the probe.
    """
    target = np.asarray(target_mm, dtype=float)
    n_tool = unit(np.asarray(rcm_mm, dtype=float) - target)
    return target + float(d_lim_mm) * n_tool, n_tool


def pd_goal(tip_mm, e_mm, de_mm, kp: float, kd: float, normal=None) -> np.ndarray:
    """Eq. 13: goal = tip + kp*e + kd*de, with e = target - beam and de its change since the last step.

    When `normal` is given, e and de are projected onto the plane first: the PD acts only on the
    in-plane beam error, and depth is left to eq. 15.
    """
    e = np.asarray(e_mm, dtype=float)
    de = np.asarray(de_mm, dtype=float)
    if normal is not None:
        e = project_onto_plane(e, normal)
        de = project_onto_plane(de, normal)
    return np.asarray(tip_mm, dtype=float) + float(kp) * e + float(kd) * de


def intersect_probe_with_plane(rcm_mm, tip_mm, n, p0_mm) -> tuple[np.ndarray, float]:
    """Eq. 14: where the probe's ray (from the RCM through the tip, on past the tip) meets the plane.

    Any point on the probe axis behind the tip may stand in for the RCM (only the direction is used).
    Returns (p_plane_mm, d_tip_mm). d_tip is signed: the paper's |P_plane - P_tip| while the surface is
    ahead of the tip, negative once the tip has gone past it, so a depth check cannot mistake
    penetration for clearance. Raises NoIntersection when the ray is parallel to the plane.
    """
    tip = np.asarray(tip_mm, dtype=float)
    d = unit(tip - np.asarray(rcm_mm, dtype=float))
    n = unit(n)
    denom = float(n @ d)
    if abs(denom) < _PARALLEL_EPS:
        raise NoIntersection(f"probe direction {d} is parallel to the plane (normal {n})")
    s = float(n @ (np.asarray(p0_mm, dtype=float) - tip)) / denom
    return tip + s * d, s


def depth_corrected_goal(goal_mm, d_lim_mm: float, d_tip_mm: float, n_tool, gain: float = 1.0) -> np.ndarray:
    """Eq. 15: goal + gain*(d_lim - d_tip)*n_tool. gain=1 is the paper's form.

    A gain below 1 is for the incremental servo (see core.py), where the correction accumulates
    over ticks and a full step each tick would make the depth loop ring.
    """
    return np.asarray(goal_mm, dtype=float) + float(gain) * (float(d_lim_mm) - float(d_tip_mm)) * unit(n_tool)


def tip_from_pose(p_mm, R, offset_mm) -> np.ndarray:
    """tip = p + R @ offset (eq. 2)."""
    return np.asarray(p_mm, dtype=float) + np.asarray(R, dtype=float) @ np.asarray(offset_mm, dtype=float)


def beam_from_pose(p_mm, R, offset_mm, plane) -> np.ndarray | None:
    """The aiming-beam spot predicted from geometry: the ray tip + s*d (s > 0, d = R@offset/|offset|)
    meeting the plane. None when the ray is parallel to the plane or points away from it."""
    plane = as_plane(plane)
    dvec = np.asarray(R, dtype=float) @ np.asarray(offset_mm, dtype=float)
    tip = np.asarray(p_mm, dtype=float) + dvec
    d = unit(dvec)
    denom = float(plane.normal @ d)
    if abs(denom) < _PARALLEL_EPS:
        return None
    s = float(plane.normal @ (plane.point_mm - tip)) / denom
    if s <= 0.0:
        return None
    return tip + s * d


class Approach:
    """The paper's transit to a new target (config approach_eq12). II: "the corresponding goal position of the
    laser tip is sent to the Micron controller. During the control, an error between the aiming beam ... and
    the target is minimized by visual servoing"; II.D: "the visual servoing is slower than the control using
    a fixed goal position". Eq. 12's fixed goal is held, without firing, until the tip is within reached_mm
    of it and a frame exposed since then has come in: the servo starts from an image of the beam where it
    now is, not from a vision-only estimate of where it was before the move (measured: 250-690 um stale at
    the tip's arrival, clamped seed 1). A goal the tip does not reach (a leg at its stroke, a hand pushing)
    counts as reached after MAX_TRANSIT_NS, so the servo takes over rather than the treatment stalling."""

    MAX_TRANSIT_NS = 500_000_000   # assumption: a 0.6 mm step takes the platform ~0.1 s

    def __init__(self):
        self.active = False
        self._start_ns: int | None = None
        self._arrived_ns: int | None = None

    def start(self, on: bool) -> None:
        """A new target: transit first if `on`."""
        self.active, self._start_ns, self._arrived_ns = bool(on), None, None

    def goal(self, stamp_ns: int, target_mm, rcm_mm, d_lim_mm: float, tip_mm, reached_mm: float,
             latest_frame: tuple | None) -> np.ndarray:
        """Eq. 12's goal; ends the transit once the tip is there and a frame since has arrived.
        latest_frame: (exposure stamp ns, beam) of the latest frame with a valid beam, or None."""
        goal, _ = goal_from_target(target_mm, rcm_mm, d_lim_mm)
        frame_stamp_ns = None if latest_frame is None else int(latest_frame[0])
        stamp_ns = int(stamp_ns)
        self._start_ns = stamp_ns if self._start_ns is None else self._start_ns
        if self._arrived_ns is None and (float(np.linalg.norm(goal - np.asarray(tip_mm, dtype=float))) <= reached_mm
                                         or stamp_ns - self._start_ns >= self.MAX_TRANSIT_NS):
            self._arrived_ns = stamp_ns
        if self._arrived_ns is not None and frame_stamp_ns is not None and frame_stamp_ns >= self._arrived_ns:
            self.active = False
        return goal


class AimServo:
    """The aim-point servo (config pd_base "aim"): goal = eq. 12 for (target + c), plus a depth trim c_z.

    The goal is where the controller's own model (the probe pivoting about the RCM) puts the beam on the
    target shifted by a learnt in-plane correction c, so a new target is a step the manipulator's own
    loop slews to at its own speed, not an integrator racing ahead of a rate-limited plant (on a 6-DOF
    platform with motor speed and acceleration limits that race is a limit cycle: the goal leads the tip
    by up to 0.9 mm and the beam swings 0-350 um at ~8 Hz).

    c integrates the beam error predicted for when the plant has closed the goal's lead (a Smith
    predictor): the error minus the beam's share of (goal - tip_model), where tip_model is the plant as
    the controller models it, following the goal with a lag plant_tau_s at a speed it measures on the
    moves (the tip's speed over 10 ms while the goal leads by more than transit_mm). What the model
    does not foresee (hand tremor the manipulator left, a push, a leg deadband) stays in the error and
    is integrated away; while the model still has more than transit_mm to go, c holds (its speed may
    be off). The same along the probe for depth (c_z). c persists across targets: the next one starts
    from what the last one learnt. All of it comes from what the controller measures (poses, the beam
    estimate) and its own commands; nothing of the plant's parameters.
    """

    SPEED_WINDOW_NS = 10_000_000   # the tip's speed from its displacement over this long (ASAP noise)

    @classmethod
    def from_config(cls, cfg: dict) -> "AimServo | None":
        """The aim servo a controller config asks for (`pd_base: aim`), else None."""
        if cfg["pd_base"] != "aim":
            return None
        return cls(cfg["ki_aim"], cfg["kz_aim"], cfg["plant_tau_s"], cfg["plant_speed0_mm_s"], cfg["transit_mm"])

    def __init__(self, ki: float, kz: float, plant_tau_s: float, speed0_mm_s: float, transit_mm: float):
        if not (0.0 <= ki < 1.0 and 0.0 <= kz < 1.0 and plant_tau_s > 0.0 and speed0_mm_s > 0.0
                and transit_mm > 0.0):
            raise ValueError("aim servo: need 0 <= ki, kz < 1 and plant_tau_s, speed0_mm_s, transit_mm > 0, got "
                             f"{ki}, {kz}, {plant_tau_s}, {speed0_mm_s}, {transit_mm}")
        self.ki, self.kz, self.plant_tau_s = float(ki), float(kz), float(plant_tau_s)
        self.speed0_mm_s, self.transit_mm = float(speed0_mm_s), float(transit_mm)
        self.reset()

    def reset(self) -> None:
        """A new program: the corrections start again; the plant's measured speed stays."""
        self.c_mm = np.zeros(3)
        self.c_z_mm = 0.0
        self.tip_model_mm: np.ndarray | None = None
        self._commanded: np.ndarray | None = None
        self._tips: list[tuple[int, np.ndarray]] = []
        self._last_ns: int | None = None
        if not hasattr(self, "speed_mm_s"):
            self.speed_mm_s = self.speed0_mm_s

    def goal(self, target_mm, rcm_mm, d_lim_mm: float) -> np.ndarray:
        """The goal for the current corrections (eq. 12 at target + c, then c_z along the probe)."""
        g, n_tool = goal_from_target(np.asarray(target_mm, dtype=float) + self.c_mm, rcm_mm, d_lim_mm)
        return g + self.c_z_mm * n_tool

    def commanded(self, goal_mm) -> None:
        """The goal actually sent this tick (after any clipping): the model's input from the next tick."""
        self._commanded = np.asarray(goal_mm, dtype=float).copy()

    def _advance(self, stamp_ns: int, tip: np.ndarray) -> None:
        """Step the plant model toward the last commanded goal; learn the plant's speed on moves."""
        stamp_ns = int(stamp_ns)
        dt_s = 0.0 if self._last_ns is None else max(0.0, (stamp_ns - self._last_ns) * 1e-9)
        self._last_ns = stamp_ns
        self._tips.append((stamp_ns, tip))
        while len(self._tips) > 2 and self._tips[1][0] <= stamp_ns - self.SPEED_WINDOW_NS:
            self._tips.pop(0)
        if self.tip_model_mm is None or self._commanded is None:
            self.tip_model_mm = tip.copy()
            return
        t0, tip0 = self._tips[0]
        span_s = (stamp_ns - t0) * 1e-9
        if span_s >= 0.5 * self.SPEED_WINDOW_NS * 1e-9:
            if float(np.linalg.norm(self._commanded - tip)) > self.transit_mm:
                speed = float(np.linalg.norm(tip - tip0)) / span_s
                # up quickly (a move's top speed), down slowly (the plant's speed varies with the pose)
                w = 0.2 if speed > self.speed_mm_s else 0.02
                self.speed_mm_s += w * (speed - self.speed_mm_s)
        step = (self._commanded - self.tip_model_mm) * (1.0 - math.exp(-dt_s / self.plant_tau_s))
        n = float(np.linalg.norm(step))
        cap = self.speed_mm_s * dt_s
        self.tip_model_mm = self.tip_model_mm + (step if n <= cap else step * (cap / n))

    def update(self, stamp_ns: int, target_mm, rcm_mm, d_lim_mm: float, plane: Plane, tip_mm, beam_mm,
               d_tip_mm: float | None) -> None:
        """One tick with the beam visible: learn c (and c_z) from the beam error and the depth error,
        against the goal the current corrections command for this target."""
        tip = np.asarray(tip_mm, dtype=float)
        self._advance(stamp_ns, tip)
        moving = self.goal(target_mm, rcm_mm, d_lim_mm) - self.tip_model_mm
        if float(np.linalg.norm(moving)) > self.transit_mm:
            return
        rcm = np.asarray(rcm_mm, dtype=float)
        n_tool = unit(rcm - tip)
        arm = float(np.linalg.norm(rcm - tip))
        gain = (arm + float(d_lim_mm)) / arm if arm > 1e-6 else 1.0    # tip motion -> beam motion, pivoting
        e = plane.in_plane(np.asarray(target_mm, dtype=float) - np.asarray(beam_mm, dtype=float))
        self.c_mm = plane.in_plane(self.c_mm + self.ki * (e - gain * plane.in_plane(moving)))
        if d_tip_mm is not None:
            self.c_z_mm += self.kz * (float(d_lim_mm) - float(d_tip_mm) - float(moving @ n_tool))

    def hold(self, stamp_ns: int, tip_mm) -> None:
        """A tick without the beam: c stays; the model and the speed keep following the plant."""
        self._advance(stamp_ns, np.asarray(tip_mm, dtype=float))
