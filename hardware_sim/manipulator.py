"""Micron's 6-DOF platform: pose solve from (tip goal, RCM, assumed offset), finite bandwidth, workspace.

The device works in the handle frame, because the platform moves relative to the handle:
  1. goal tip g and RCM r into the handle frame; a = unit(g - r) is the wanted probe axis;
  2. R_rel = Exp(w) R_n with w the minimal rotation taking the neutral axis R_n u (u = assumed offset
     direction) onto a, so the roll about the axis is deterministic; p_rel = g - R_rel @ offset;
  3. the TRUE tip of that pose is kept inside the workspace cylinder around the neutral true tip
     (4 mm long, 4 mm diameter, axis along the neutral probe axis), shifting the pose if needed;
  4. the pose vector (p_rel, w) follows its setpoint through a second-order loop (about 100 Hz,
     FIGURES: 84-123 Hz), discretised exactly (zero-order hold), so hand motion enters as a
     disturbance the loop rejects within its bandwidth; the tip is also hard-stopped at the cylinder.
Disabled or locked, the setpoint is the neutral relative pose.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from .geometry import matrix_to_rotvec, minimal_rotvec, rotvec_to_matrix
from .params import ManipulatorParams


def second_order_zoh(bandwidth_hz: float, damping: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of y'' = wn^2 (u - y) - 2 zeta wn y' (state [y, y'])."""
    wn = 2.0 * math.pi * bandwidth_hz
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
    B = np.array([[0.0], [wn * wn]])
    aug = np.zeros((3, 3))
    aug[:2, :2] = A
    aug[:2, 2:] = B
    E = expm(aug * dt_s)
    return E[:2, :2], E[:2, 2]


class Workspace:
    """Cylinder around the neutral tip in the handle frame."""

    def __init__(self, centre: np.ndarray, axis: np.ndarray, length_mm: float, diameter_mm: float):
        self.centre = np.asarray(centre, float)
        self.axis = np.asarray(axis, float) / np.linalg.norm(axis)
        self.half_len = 0.5 * length_mm
        self.radius = 0.5 * diameter_mm

    def clamp(self, tip: np.ndarray) -> tuple[np.ndarray, bool]:
        """Correction to add to `tip` to bring it inside, and whether it was outside."""
        d = tip - self.centre
        ax = float(d @ self.axis)
        rad = d - ax * self.axis
        r = math.sqrt(float(rad @ rad))
        ax_c = min(max(ax, -self.half_len), self.half_len)
        scale = self.radius / r if r > self.radius else 1.0
        if ax_c == ax and scale == 1.0:
            return np.zeros(3), False
        return (ax_c * self.axis + rad * scale) - d, True


class Manipulator:
    def __init__(self, p: ManipulatorParams, dt_s: float, R_n: np.ndarray, p_n: np.ndarray,
                 true_offset_mm: np.ndarray, nominal_offset_mm: np.ndarray):
        self.p = p
        self.Ad, self.Bd = second_order_zoh(p.bandwidth_hz, p.damping_ratio, dt_s)
        self.R_n = np.asarray(R_n, float)
        self.p_n = np.asarray(p_n, float)
        self.o_true = np.asarray(true_offset_mm, float)
        self.workspace = Workspace(self.p_n + self.R_n @ self.o_true, self.R_n @ (self.o_true / np.linalg.norm(self.o_true)),
                                   p.workspace_length_mm, p.workspace_diameter_mm)
        self.neutral_u = np.concatenate([self.p_n, np.zeros(3)])
        self.y = self.neutral_u.copy()
        self.v = np.zeros(6)
        self.at_rest = True
        self.enabled = False
        self.goal_tip: np.ndarray | None = None
        self.goal_rcm: np.ndarray | None = None
        self._set_offset(np.asarray(nominal_offset_mm, float))
        self.saturated = False
        self.R_rel = self.R_n.copy()
        self.p_rel = self.p_n.copy()

    def _set_offset(self, offset_mm: np.ndarray) -> None:
        self.o_cmd = np.array(offset_mm, dtype=np.float64)
        self.b_h = self.R_n @ (self.o_cmd / np.linalg.norm(self.o_cmd))  # neutral assumed axis, handle frame

    @property
    def active(self) -> bool:
        return self.enabled and not self.p.locked and self.goal_tip is not None

    def set_goal(self, tip_mm, rcm_mm, offset_mm=None) -> None:
        self.goal_tip = np.array(tip_mm, dtype=np.float64).reshape(3)
        self.goal_rcm = np.array(rcm_mm, dtype=np.float64).reshape(3)
        if offset_mm is not None:
            self._set_offset(np.asarray(offset_mm, float).reshape(3))

    def desired(self, R_h: np.ndarray, p_h: np.ndarray) -> tuple[np.ndarray, bool]:
        """Setpoint (p_rel, w) in the handle frame for the current goal, and whether it was clipped."""
        RT = R_h.T
        g_h = RT @ (self.goal_tip - p_h)
        axis = RT @ (self.goal_tip - self.goal_rcm)
        norm = math.sqrt(float(axis @ axis))
        # a goal on the RCM itself defines no axis: keep the neutral one
        w = minimal_rotvec(self.b_h, axis / norm) if norm > 1e-9 else np.zeros(3)
        R_rel = rotvec_to_matrix(w) @ self.R_n
        p_rel = g_h - R_rel @ self.o_cmd
        corr, clipped = self.workspace.clamp(p_rel + R_rel @ self.o_true)
        if clipped:
            p_rel = p_rel + corr
        return np.concatenate([p_rel, w]), clipped

    def command(self, R_h: np.ndarray, p_h: np.ndarray) -> tuple[np.ndarray, bool] | None:
        """This tick's (command, clipped): the goal's when active, else neutral; None when at rest
        (nothing to move: the tick is skipped)."""
        if self.active:
            return self.desired(R_h, p_h)
        if self.at_rest:
            self.saturated = False
            return None
        return self.neutral_u, False

    def step(self, R_h: np.ndarray, p_h: np.ndarray) -> None:
        """Advance one tick with the handle at (R_h, p_h); updates R_rel, p_rel, saturated."""
        cmd = self.command(R_h, p_h)
        if cmd is None:
            return
        u, clipped = cmd
        A, B = self.Ad, self.Bd
        y = A[0, 0] * self.y + A[0, 1] * self.v + B[0] * u
        v = A[1, 0] * self.y + A[1, 1] * self.v + B[1] * u
        R_rel = rotvec_to_matrix(y[3:]) @ self.R_n
        corr, hit = self.workspace.clamp(y[:3] + R_rel @ self.o_true)
        if hit:  # hard stop at the workspace edge
            y[:3] += corr
            v[:3] = 0.0
        self.y, self.v = y, v
        self.R_rel, self.p_rel = R_rel, y[:3]
        self.saturated = clipped or hit
        if not self.active and float(np.abs(y - u).max()) < 1e-12 and float(np.abs(v).max()) < 1e-9:
            self.y, self.v, self.at_rest = u.copy(), np.zeros(6), True
            self.R_rel, self.p_rel = self.R_n.copy(), self.p_n.copy()
        else:
            self.at_rest = False


class StewartManipulator(Manipulator):
    """The same pose solve, driven by a Gough-Stewart platform of six linear motors (realism `stewart`).

    Joints: b_i on a circle of the handle (radius base_radius_mm, `joint_height_mm` below the neutral
    platform origin, pairs `base_spread_deg` apart) and q_i on the tool mount (platform_radius_mm,
    pairs `platform_spread_deg` apart, rotated 60 deg from the base pairs). Each tick: the setpoint
    pose's leg lengths (inverse kinematics), each motor's own loop toward its length (first order at
    `loop_bandwidth_hz`, no motion inside the deadband, the six commands scaled together to the speed
    and acceleration limits, a motor stuck from rest until its command exceeds the breakaway speed, within +-stroke/2 of neutral), then the pose
    those lengths give (forward kinematics: one Newton step from the last pose, exact to well under
    a nanometre at these per-tick changes). The tip's reachable speed therefore depends on the pose.
    """

    def __init__(self, p: ManipulatorParams, s, dt_s: float, R_n: np.ndarray, p_n: np.ndarray,
                 true_offset_mm: np.ndarray, nominal_offset_mm: np.ndarray):
        super().__init__(p, dt_s, R_n, p_n, true_offset_mm, nominal_offset_mm)
        self.s = s
        self.dt_s = dt_s
        tb = np.radians([k * 120.0 + sgn * 0.5 * s.base_spread_deg for k in range(3) for sgn in (-1, 1)])
        tp = np.radians([k * 120.0 + 60.0 + sgn * 0.5 * s.platform_spread_deg for k in range(3) for sgn in (1, -1)])
        tp = np.roll(tp, 1)  # leg i joins base joint i to the nearest mount joint of the neighbouring pair
        # handle frame: the neutral platform origin is p_n; the base circle lies joint_height_mm below it
        self.b = np.stack([s.base_radius_mm * np.cos(tb), s.base_radius_mm * np.sin(tb),
                           np.full(6, -s.joint_height_mm)], axis=1) @ self.R_n.T + self.p_n
        self.q = np.stack([s.platform_radius_mm * np.cos(tp), s.platform_radius_mm * np.sin(tp), np.zeros(6)], axis=1)
        self.L0 = self.leg_lengths(self.p_n, self.R_n)
        self.L = self.L0.copy()
        self.Ldot = np.zeros(6)
        self.half_stroke = 0.5 * s.stroke_mm
        self.k_loop = 2.0 * math.pi * s.loop_bandwidth_hz
        self.stroke_hit = False
        self._J = np.empty((6, 6))
        self._k = 0

    def leg_lengths(self, p_rel: np.ndarray, R_rel: np.ndarray) -> np.ndarray:
        legs = p_rel + self.q @ R_rel.T - self.b
        return np.sqrt(np.einsum("ij,ij->i", legs, legs))

    def _forward(self, L: np.ndarray) -> None:
        """One Newton step of the forward kinematics from the current pose toward leg lengths L."""
        R = self.R_rel
        a = self.q @ R.T
        legs = self.p_rel + a - self.b
        lens = np.sqrt(np.einsum("ij,ij->i", legs, legs))
        n = legs / lens[:, None]
        J = self._J
        J[:, :3] = n                            # dL / d(p, rotation increment in the handle frame)
        J[:, 3] = a[:, 1] * n[:, 2] - a[:, 2] * n[:, 1]
        J[:, 4] = a[:, 2] * n[:, 0] - a[:, 0] * n[:, 2]
        J[:, 5] = a[:, 0] * n[:, 1] - a[:, 1] * n[:, 0]
        dx = np.linalg.solve(J, L - lens)
        wx, wy, wz = dx[3], dx[4], dx[5]
        # a rotation increment of micro-radians: first order, re-orthonormalised now and then
        R = R + np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]) @ R
        self._k += 1
        if self._k % 500 == 0:
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
        self.R_rel = R
        self.p_rel = self.p_rel + dx[:3]

    def step(self, R_h: np.ndarray, p_h: np.ndarray) -> None:
        cmd = self.command(R_h, p_h)
        if cmd is None:
            return
        u, clipped = cmd
        s, dt = self.s, self.dt_s
        target = self.leg_lengths(u[:3], rotvec_to_matrix(u[3:]) @ self.R_n)
        err = target - self.L
        v_cmd = self.k_loop * err
        v_cmd[np.abs(err) < s.deadband_um * 1e-3] = 0.0
        # the limits scale all six commands together, so the legs stay coordinated and the pose moves
        # toward its setpoint (per-leg clipping would swing the tip millimetres off the path)
        peak = float(np.abs(v_cmd).max())
        if peak > s.max_speed_mm_s:
            v_cmd *= s.max_speed_mm_s / peak
        stuck = (self.Ldot == 0.0) & (np.abs(v_cmd) < s.breakaway_speed_mm_s)
        v_cmd[stuck] = 0.0
        dv = v_cmd - self.Ldot
        peak = float(np.abs(dv).max())
        if peak > s.max_accel_mm_s2 * dt:
            dv *= s.max_accel_mm_s2 * dt / peak
        v = self.Ldot + dv
        v[v_cmd == 0.0] = 0.0      # a motor told to stop halts at once (the friction drive holds)
        L = self.L + v * dt
        lo, hi = self.L0 - self.half_stroke, self.L0 + self.half_stroke
        self.stroke_hit = bool(np.any((L < lo) | (L > hi)))
        L = np.clip(L, lo, hi)
        v[(L == lo) | (L == hi)] = 0.0
        self.L, self.Ldot = L, v
        if np.any(v):
            self._forward(L)
        self.saturated = clipped or self.stroke_hit
        if not self.active and not np.any(v) and float(np.abs(target - L).max()) < s.deadband_um * 1e-3:
            self.at_rest = True
        else:
            self.at_rest = False
