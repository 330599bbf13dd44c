"""A pure closed loop around the controller, with no simulator.

The toy plant: the manipulator's achieved tip and RCM follow the commanded goal with a first-order lag
(~100 Hz); the platform pose is derived from them with the offset the controller sent (the device's
belief) while the tool's true, bent offset decides where the real tip and beam are, so eq. 12 alone misses.
ASAP measures the pose at 1 kHz with a little noise. Vision sees the true beam plus noise at 30 Hz and
delivers one frame late; frames taken while the laser fires and just after are saturated (beam invalid).
A fire request burns where the true beam is and the laser event comes back after the pulse. Optional
residual hand tremor (8-12 Hz), a constant push and an axial travel limit disturb the platform.
A rate-limited plant stands in for a motor-driven platform (a Gough-Stewart one): the tip's velocity is
the first-order loop's, capped in speed and acceleration, and ASAP reports the pose a few ticks late.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.controller.core import Controller
from services.controller.programs import Treat
from orchestrator.patterns import paper_pattern, plane_frame
from services.controller.servo import Plane, beam_from_pose, unit

# Platform frame +z points from the platform down to the tip (conventions.md): Rx(pi) at neutral.
R0 = np.diag([1.0, -1.0, -1.0])


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def rotation_aligning(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b (Rodrigues)."""
    a, b = unit(a), unit(b)
    v = np.cross(a, b)
    c = float(a @ b)
    K = _skew(v)
    return np.eye(3) + K + K @ K / (1.0 + c)


def small_rotation(rotvec) -> np.ndarray:
    th = float(np.linalg.norm(rotvec))
    if th < 1e-15:
        return np.eye(3)
    K = _skew(np.asarray(rotvec) / th)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def plane_axes(plane: Plane) -> tuple[np.ndarray, np.ndarray]:
    ex = np.array([1.0, 0.0, 0.0])
    a = unit(ex - float(ex @ plane.normal) * plane.normal)
    return a, np.cross(plane.normal, a)


def ring_pattern(plane: Plane) -> np.ndarray:
    """The session's plan (orchestrator.patterns.paper_pattern: 5 + 11 + 16 = 32 targets ~600 µm
    apart on circles of 1, 2 and 3 mm) centred on plane.point_mm."""
    return plane_frame(plane.point_mm, plane.normal, plane_axes(plane)[0]).to_mm(paper_pattern().targets_uv_mm)


def pose_from_goal(tip_mm, rcm_mm, offset_mm) -> tuple[np.ndarray, np.ndarray]:
    """The platform pose that puts p + R@offset at tip with the probe axis through the RCM."""
    d = unit(np.asarray(tip_mm) - np.asarray(rcm_mm))
    R = rotation_aligning(R0 @ unit(offset_mm), d) @ R0
    return np.asarray(tip_mm) - R @ np.asarray(offset_mm), R


@dataclass
class ToyConfig:
    seed: int = 0
    dt_ns: int = 1_000_000  # ASAP at 1 kHz
    frame_period_ns: float = 1e9 / 30.0
    # None: each frame's result arrives with the next frame (one frame of latency, processing done before
    # the next capture, as in the paper); a number: that latency in ns (e.g. a slow vision pipeline).
    vision_latency_ns: float | None = None
    vision_noise_mm: float = 0.010  # per axis
    invalid_frames_after_fire: int = 2
    laser_pulse_ns: int = 20_000_000  # 20 ms (paper)
    bandwidth_hz: float = 100.0
    true_offset_mm: tuple = (-0.694, 0.115, 54.153)  # paper's recovered offsets
    calibrated_offset_mm: tuple = (-0.62, 0.05, 54.10)  # residual calibration error ~0.1 mm
    plane_normal: tuple = (0.03, -0.02, 1.0)  # a slightly tilted slide
    plane_point_mm: tuple = (0.0, 0.0, 0.0)
    rcm_mm: tuple = (-6.0, 1.0, 20.0)
    asap_noise_mm: float = 0.003
    asap_rot_noise_rad: float = 3e-5
    tremor_rms_mm: float = 0.0  # residual hand tremor on the platform after the manipulator's rejection
    push_mm: tuple = (0.0, 0.0, 0.0)  # a constant push on the platform
    tip_z_min_mm: float | None = None  # axial travel limit: the achieved tip cannot go lower
    start_error_mm: tuple = (0.3, -0.2, 0.5)
    # a motor-driven platform: the tip's speed (mm/s) and acceleration (mm/s^2) are capped (None: not),
    # and the pose ASAP reports is this many ticks old
    max_speed_mm_s: float | None = None
    max_accel_mm_s2: float | None = None
    pose_latency_ticks: int = 0


class ToyLoop:
    def __init__(self, ctrl: Controller, cfg: ToyConfig, plane: Plane, start_tip_mm):
        self.ctrl, self.cfg, self.plane = ctrl, cfg, plane
        self.rng = np.random.default_rng(cfg.seed)
        self.true_offset = np.asarray(cfg.true_offset_mm, dtype=float)
        self.rcm = np.asarray(cfg.rcm_mm, dtype=float)
        self.tip_a = np.asarray(start_tip_mm, dtype=float) + np.asarray(cfg.start_error_mm)
        self.rcm_a = self.rcm.copy()
        self.goal_tip, self.goal_rcm = self.tip_a.copy(), self.rcm_a.copy()
        self.offset_cmd = ctrl.offset_mm
        self.alpha = 1.0 - np.exp(-2 * np.pi * cfg.bandwidth_hz * cfg.dt_ns * 1e-9)
        self.tip_v = np.zeros(3)          # the rate-limited plant's tip velocity (mm/s)
        self.poses: list = []             # true poses, oldest first, for the pose latency
        self.max_lead_mm = 0.0            # the largest goal-to-tip distance seen (a servo outrunning its plant)
        self.t_ns = 0
        self.next_frame_ns = 0.0
        self.vision_queue: list = []  # (due_ns or None = with the next frame, frame_stamp, valid, beam, tip)
        self.laser_queue: list = []  # (due_ns, target_id, burn_id)
        self.invalid_until_ns = -1
        self.vision_enabled = True
        self.force_invalid = False
        self.burns: list = []  # (stamp_ns, target_id, point, eye transform at the burn)
        self.hooks: list = []  # fn(loop, t_ns) called at the start of every tick (inject conditions)
        self.eye_T_fn = None  # fn(t_ns) -> 4x4: the eye's motion since the plan (None: still)
        self.plane0 = plane
        self.last_event_ns: int | None = None
        self.fires = 0
        tremor = []
        if cfg.tremor_rms_mm > 0:
            f = self.rng.uniform(8.0, 12.0, size=(3, 4))
            ph = self.rng.uniform(0, 2 * np.pi, size=(3, 4))
            # sum of 12 unit sines has mean square 6: scale the 3D RMS to tremor_rms_mm
            amp = cfg.tremor_rms_mm / np.sqrt(6.0)
            tremor = (f, ph, amp)
        self.tremor = tremor

    def disturbance(self, t_ns: int) -> np.ndarray:
        d = np.asarray(self.cfg.push_mm, dtype=float).copy()
        if self.tremor:
            f, ph, amp = self.tremor
            d += amp * np.sin(2 * np.pi * f * t_ns * 1e-9 + ph).sum(axis=1)
        return d

    def true_pose(self):
        p, R = pose_from_goal(self.tip_a, self.rcm_a, self.offset_cmd)
        return p + self.disturbance(self.t_ns), R

    def true_beam(self, p, R):
        return beam_from_pose(p, R, self.true_offset, self.plane)

    def eye_T(self, t_ns: int) -> np.ndarray:
        return np.eye(4) if self.eye_T_fn is None else self.eye_T_fn(t_ns)

    def step(self) -> None:
        cfg, ctrl, t = self.cfg, self.ctrl, self.t_ns
        for hook in self.hooks:
            hook(self, t)
        if self.eye_T_fn is not None:
            self.plane = self.plane0.transformed(self.eye_T(t))
        while self.laser_queue and self.laser_queue[0][0] <= t:
            _, tid, bid = self.laser_queue.pop(0)
            self.last_event_ns = t
            ctrl.on_laser_event(t, tid, bid)
        capture = t >= self.next_frame_ns
        while self.vision_queue and (self.vision_queue[0][0] <= t if self.vision_queue[0][0] is not None
                                     else capture):
            _, fs, valid, beam, tip = self.vision_queue.pop(0)
            ctrl.on_vision(fs, valid, beam, None if valid else "saturated", tip)
        p, R = self.true_pose()
        if capture:
            self.next_frame_ns += cfg.frame_period_ns
            if self.vision_enabled:
                valid = t >= self.invalid_until_ns and not self.force_invalid
                beam = self.true_beam(p, R)
                meas = beam + self.rng.normal(0, cfg.vision_noise_mm, 3) if (valid and beam is not None) else None
                tip = p + R @ self.true_offset + self.rng.normal(0, 0.02, 3)
                due = None if cfg.vision_latency_ns is None else t + cfg.vision_latency_ns
                self.vision_queue.append((due, t, meas is not None, meas, tip))
        self.poses.append((p, R))
        p_seen, R_seen = self.poses.pop(0) if len(self.poses) > cfg.pose_latency_ticks else self.poses[0]
        p_m = p_seen + self.rng.normal(0, cfg.asap_noise_mm, 3)
        R_m = small_rotation(self.rng.normal(0, cfg.asap_rot_noise_rad, 3)) @ R_seen
        out = ctrl.on_pose(t, p_m, R_m, p_m + np.array([0.0, 0.0, 60.0]), R0)
        if out.goal is not None:
            self.goal_tip, self.goal_rcm, self.offset_cmd = out.goal.tip_mm, out.goal.rcm_mm, out.goal.offset_mm
        if out.fire is not None:
            self.fires += 1
            self.burns.append((t, out.fire.target_id, self.true_beam(p, R), self.eye_T(t)))
            self.invalid_until_ns = t + cfg.invalid_frames_after_fire * cfg.frame_period_ns
            self.laser_queue.append((t + cfg.laser_pulse_ns, out.fire.target_id, self.fires))
        # plant: first-order lag towards the goal (rate-limited when so configured), then the axial travel limit
        self.max_lead_mm = max(self.max_lead_mm, float(np.linalg.norm(self.goal_tip - self.tip_a)))
        if cfg.max_speed_mm_s is None and cfg.max_accel_mm_s2 is None:
            self.tip_a = self.tip_a + self.alpha * (self.goal_tip - self.tip_a)
        else:
            dt = cfg.dt_ns * 1e-9
            v = self.alpha * (self.goal_tip - self.tip_a) / dt
            if cfg.max_speed_mm_s is not None:
                v = v * min(1.0, cfg.max_speed_mm_s / max(float(np.linalg.norm(v)), 1e-12))
            if cfg.max_accel_mm_s2 is not None:
                dv = v - self.tip_v
                v = self.tip_v + dv * min(1.0, cfg.max_accel_mm_s2 * dt / max(float(np.linalg.norm(dv)), 1e-12))
            self.tip_v = v
            self.tip_a = self.tip_a + v * dt
        self.rcm_a = self.rcm_a + self.alpha * (self.goal_rcm - self.rcm_a)
        if cfg.tip_z_min_mm is not None and self.tip_a[2] < cfg.tip_z_min_mm:
            axis = unit(self.rcm_a - self.tip_a)
            self.tip_a = self.tip_a + axis * (cfg.tip_z_min_mm - self.tip_a[2]) / axis[2]
        self.t_ns += cfg.dt_ns

    def run(self, max_s: float, stop_when_done: bool = True) -> None:
        end = self.t_ns + int(max_s * 1e9)
        while self.t_ns < end:
            self.step()
            if stop_when_done and self.ctrl.program_done:
                break


def make_treat_loop(threshold_um=50.0, mode="automated", rate_hz=None, toy: ToyConfig | None = None,
                    config: dict | None = None, tracking=False, zones=(), phase="treat", enable=True,
                    n_targets: int | None = None):
    """A controller set up for the 32-target ring (or its first n_targets) on the toy's plane, and its
    loop (not yet run)."""
    toy = toy or ToyConfig()
    plane = Plane.make(toy.plane_normal, toy.plane_point_mm)
    ctrl = Controller(config)
    ctrl.set_calibration(toy.calibrated_offset_mm)
    ctrl.set_plane(plane.normal, plane.point_mm)
    ctrl.set_phase(phase)
    ctrl.set_operator_enable(enable)
    targets = ring_pattern(plane)[:n_targets]
    prog = Treat(targets_mm=targets, target_ids=tuple(range(len(targets))), threshold_um=threshold_um,
                 d_lim_mm=ctrl.config["d_lim_mm"], rcm_mm=toy.rcm_mm, mode=mode, rate_hz=rate_hz,
                 avoidance_zones=zones, tracking=tracking)
    ctrl.start_program(prog, 0)
    start_tip = targets[0] + ctrl.config["d_lim_mm"] * unit(np.asarray(toy.rcm_mm) - targets[0])
    return ctrl, ToyLoop(ctrl, toy, plane, start_tip), targets


def burn_errors_um(loop: ToyLoop, targets: np.ndarray) -> np.ndarray:
    """In-plane distance from each burn to its target (µm), in the eye's plan-time frame (a burn moves
    with the eye, so it is carried back by the inverse of the eye's transform at the burn)."""
    errs = []
    n = loop.plane0.normal
    for _, tid, pt, T in loop.burns:
        pt_plan = T[:3, :3].T @ (pt - T[:3, 3])
        d = pt_plan - targets[tid]
        errs.append(np.linalg.norm(d - float(d @ n) * n) * 1e3)
    return np.array(errs)
