"""The controller: goal commands at the pose rate and the fire decision (paper section II.D, Fig. 3).

Pure and event-driven: every input carries the device's stamp and nothing reads a wall clock, so the same
event sequence gives the same outputs. The Zenoh node (node.py) only feeds events in and publishes what
comes out.

Goal law (config "pd_base"):
- "goal" (default): the incremental form of eqs. 13+15, goal_k = goal_{k-1} + kp*e + kd*de +
  kz*(d_lim - d_tip)*n_tool. Starting from the last commanded goal rather than the measured tip gives the
  loop integral action: a constant push on the tool (or the manipulator's residual of hand motion) is
  driven out of the beam error instead of leaving e = push/kp, and tremor residual is attenuated
  instead of amplified (see the toy-loop test that compares the two).
- "tip": the paper's literal eq. 13 from the measured tip with eq. 15 (set kz=1 for the paper's form).
Eq. 12 alone is used whenever the beam is not visible: the latest frame had no valid beam (saturation
while firing, a burnt spot, lost), the latest valid one is older than beam_visible_max_age_s, or no
frame has corrected the filter yet. Hold/Trajectory programs command the tip directly (no eq. 12-15).

Firing (Fig. 3, trigger.py): armed while the filtered error is under the threshold; while armed the
interlock is asked (each refusal counted, at most once per ask_period_s); the fire request goes out when
the interlock passes and a frame taken since arming confirms the error; then the goal is held until the
device's laser event (and its pulse) and the next unburnt target is taken.
"""
from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from . import interlock as il
from .config import DEFAULT_CONFIG
from .kalman import BeamEstimator
from .outputs import BurnRecord, ControllerState, FireRequest, GoalCommand, TickOutput
from .programs import Hold, Trajectory, Treat
from .servo import (
    NoIntersection,
    Plane,
    beam_from_pose,
    depth_corrected_goal,
    goal_from_target,
    intersect_probe_with_plane,
    pd_goal,
    tip_from_pose,
    unit,
)
from .trigger import AUTOMATED, FIRING, MANUAL, FrameCheck, Trigger

TREAT_PHASE = il.TREAT_PHASE


def _vec3(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {v!r}")
    return a


def _clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= max_norm else v * (max_norm / n)


def _is_rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return (T.shape == (4, 4) and np.all(np.isfinite(T)) and np.allclose(T[3], [0, 0, 0, 1], atol=1e-9)
            and np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0)


class Controller:
    def __init__(self, config: dict | None = None):
        cfg = dict(DEFAULT_CONFIG)
        for k, v in (config or {}).items():
            if k not in DEFAULT_CONFIG:
                raise ValueError(f"unknown controller config key {k!r}; known: {sorted(DEFAULT_CONFIG)}")
            cfg[k] = v
        if cfg["pd_base"] not in ("goal", "tip"):
            raise ValueError(f"pd_base must be 'goal' or 'tip', not {cfg['pd_base']!r}")
        self.config = cfg
        self._offset = _vec3("offset_mm", cfg["offset_mm"])
        self.estimator = BeamEstimator(
            cfg["kalman_q_mm2_per_s"], cfg["kalman_r_mm2"], p0_mm2=cfg["kalman_p0_mm2"],
            velocity=cfg["kalman_velocity"], history_s=cfg["pose_history_s"],
            gate_chi2=cfg["kalman_gate_chi2"], gate_resets_after=cfg["kalman_gate_resets_after"])
        self.interlock = il.Interlock()
        self._plan_plane: Plane | None = None
        self._phase = "idle"
        self._operator_enable = False
        # tracker
        self._T = np.eye(4)
        self._tracker_healthy = False
        self._tracker_stamp_ns: int | None = None
        # latest inputs
        self._now: int | None = None
        self._tip: np.ndarray | None = None
        self._d_tip: float | None = None
        self._tips: deque = deque()  # (stamp_ns, tip_mm) for the vision-tip diagnostic
        self._frame_stamp: int | None = None
        self._frame_valid = False
        self._frame_reason: str | None = None
        self._valid_frame: tuple[int, np.ndarray] | None = None  # (stamp, beam) of the latest valid frame
        self._tip_discrepancy_um: float | None = None
        self.out_of_order_frames = 0
        self.bad_poses = 0
        # program
        self._program = None
        self._program_start: int | None = None
        self._paused_ns: int | None = None   # device stamp the running program was paused at
        self._done = False
        self._fault: str | None = None
        self._goal_tip: np.ndarray | None = None
        self._goal_rcm: np.ndarray | None = None
        self._goal_mode: str | None = None
        self._prev_e: np.ndarray | None = None
        # treat
        self._trigger: Trigger | None = None
        self._idx: int | None = None
        self._burnt: set[int] = set()
        self._pending: dict | None = None
        self._shot_id = 0
        self.burns: list[BurnRecord] = []
        self.unexpected_laser_events = 0
        self.device_refusal_counts: dict[str, int] = {}
        self._hold_until_ns: int | None = None
        self._err_um: float | None = None
        self._meas_err_um: float | None = None

    # --- settings -----------------------------------------------------------------------------
    def set_calibration(self, offset_mm, image_lag_s: float = 0.0) -> None:
        """New tool offset (eq. 3) and image lag: the learnt bias belonged to the old ones, so it is forgotten."""
        self._offset = _vec3("offset_mm", offset_mm)
        lag = float(image_lag_s)
        if not (math.isfinite(lag) and abs(lag) < 0.1):
            raise ValueError(f"image_lag_s must be finite and under 0.1 s, got {image_lag_s!r}")
        self.estimator.image_lag_ns = int(round(lag * 1e9))
        self.estimator.reset()

    def set_plane(self, normal, point_mm) -> None:
        """The reconstructed plane at plan time (tracking moves it with the eye)."""
        self._plan_plane = Plane.make(_vec3("normal", normal), _vec3("point_mm", point_mm))
        self.estimator.reset()
        self.estimator.set_normal(self._plan_plane.normal)

    def set_phase(self, phase: str) -> None:
        self._phase = str(phase)

    def set_operator_enable(self, enabled: bool) -> None:
        self._operator_enable = bool(enabled)

    @property
    def offset_mm(self) -> np.ndarray:
        return self._offset.copy()

    @property
    def phase(self) -> str:
        return self._phase

    @property
    def tip_mm(self) -> np.ndarray | None:
        """The latest ASAP tip (p + R @ calibrated offset)."""
        return None if self._tip is None else self._tip.copy()

    @property
    def beam_mm(self) -> np.ndarray | None:
        """The latest beam estimate (geometry + filtered bias)."""
        return self.estimator.estimate_mm

    @property
    def burnt_ids(self) -> list[int]:
        return sorted(self._burnt)

    # --- geometry now -------------------------------------------------------------------------
    def _tracking(self) -> bool:
        return isinstance(self._program, Treat) and self._program.tracking

    def _plane(self) -> Plane | None:
        if self._plan_plane is None:
            return None
        return self._plan_plane.transformed(self._T) if self._tracking() else self._plan_plane

    def _moved(self, pts: np.ndarray) -> np.ndarray:
        if not self._tracking():
            return pts
        return pts @ self._T[:3, :3].T + self._T[:3, 3]

    def _tracker_ok(self, now: int) -> bool:
        return (self._tracker_healthy and self._tracker_stamp_ns is not None
                and now - self._tracker_stamp_ns <= self.config["tracker_stale_after_s"] * 1e9)

    def _beam_visible(self, now: int) -> bool:
        return (self._frame_valid and self._valid_frame is not None and self.estimator.calibrated
                and now - self._valid_frame[0] <= self.config["beam_visible_max_age_s"] * 1e9)

    # --- programs -----------------------------------------------------------------------------
    def start_program(self, program, stamp_ns: int) -> None:
        stamp_ns = int(stamp_ns)
        if isinstance(program, Hold):
            program = Hold(_vec3("tip_mm", program.tip_mm), _vec3("rcm_mm", program.rcm_mm))
        elif isinstance(program, Trajectory):
            program = self._checked_trajectory(program)
        elif isinstance(program, Treat):
            program = self._checked_treat(program)
        else:
            raise TypeError(f"unknown program {type(program).__name__}; expected Hold, Trajectory or Treat")
        self._program = program
        self._program_start = stamp_ns
        self._paused_ns = None
        self._done = False
        self._fault = None
        self._prev_e = None
        self._pending = None
        self._trigger = None
        self._idx = None
        self._hold_until_ns = None
        self._err_um = self._meas_err_um = None
        if isinstance(program, Treat):
            self._burnt = set()
            self.burns = []
            self._trigger = Trigger(program.threshold_um, program.mode, program.rate_hz,
                                    ask_period_ns=int(self.config["ask_period_s"] * 1e9))
            self._trigger.start(stamp_ns)
            self._idx = 0

    def pause(self, stamp_ns: int) -> None:
        """Hold the running program where it is: the goal stays, nothing fires, its clock stops."""
        if self._program is not None and self._paused_ns is None:
            self._paused_ns = int(stamp_ns)

    def resume(self, stamp_ns: int) -> None:
        """Go on from where the pause held: a trajectory's time restarts where it stopped."""
        if self._paused_ns is not None:
            if self._program_start is not None:
                self._program_start += int(stamp_ns) - self._paused_ns
            self._paused_ns = None

    @property
    def paused(self) -> bool:
        return self._paused_ns is not None

    def stop_program(self) -> None:
        """Back to idle: no goals, no firing."""
        self._paused_ns = None
        self._program = None
        self._trigger = None
        self._pending = None

    @staticmethod
    def _checked_trajectory(p: Trajectory) -> Trajectory:
        wps = []
        for i, w in enumerate(p.waypoints):
            t_s, tip, rcm = w
            wps.append((float(t_s), _vec3(f"waypoints[{i}].tip_mm", tip), _vec3(f"waypoints[{i}].rcm_mm", rcm)))
        if not wps:
            raise ValueError("Trajectory needs at least one waypoint")
        if any(b[0] <= a[0] for a, b in zip(wps, wps[1:])):
            raise ValueError("Trajectory waypoint times must increase strictly")
        return Trajectory(tuple(wps))

    def _checked_treat(self, p: Treat) -> Treat:
        cfg = self.config
        targets = np.asarray(p.targets_mm, dtype=float)
        if targets.ndim != 2 or targets.shape[1] != 3 or len(targets) == 0 or not np.all(np.isfinite(targets)):
            raise ValueError(f"Treat.targets_mm: expected a finite (N, 3) array, got shape {targets.shape}")
        ids = tuple(int(i) for i in p.target_ids)
        if len(ids) != len(targets) or len(set(ids)) != len(ids):
            raise ValueError("Treat.target_ids: one unique id per target")
        if p.rcm_mm is None:
            raise ValueError("Treat.rcm_mm is required")
        if self._plan_plane is None:
            raise ValueError("Treat needs a plane: call set_plane first")
        if p.mode not in (AUTOMATED, MANUAL):
            raise ValueError(f"Treat.mode must be {AUTOMATED!r} or {MANUAL!r}, not {p.mode!r}")
        zones = []
        for i, z in enumerate(p.avoidance_zones):
            c, r = z
            if not float(r) > 0:
                raise ValueError(f"Treat.avoidance_zones[{i}]: radius must be > 0")
            zones.append((_vec3(f"avoidance_zones[{i}].centre_mm", c), float(r)))
        return Treat(
            targets_mm=targets, target_ids=ids,
            threshold_um=float(cfg["threshold_um"] if p.threshold_um is None else p.threshold_um),
            d_lim_mm=float(cfg["d_lim_mm"] if p.d_lim_mm is None else p.d_lim_mm),
            rcm_mm=_vec3("Treat.rcm_mm", p.rcm_mm), mode=p.mode,
            rate_hz=float(cfg["manual_rate_hz"] if p.rate_hz is None else p.rate_hz),
            avoidance_zones=tuple(zones), tracking=bool(p.tracking))

    @property
    def program_done(self) -> bool:
        return self._done

    @property
    def progress(self) -> float:
        p = self._program
        if p is None:
            return 0.0
        if isinstance(p, Treat):
            return len(self._burnt & set(p.target_ids)) / len(p.target_ids)
        if isinstance(p, Trajectory):
            if self._now is None:
                return 0.0
            t_end = p.waypoints[-1][0]
            t = (self._now - self._program_start) * 1e-9
            return 1.0 if t_end <= 0 else float(np.clip(t / t_end, 0.0, 1.0))
        return 1.0 if self._done else 0.0

    @property
    def fault(self) -> str | None:
        return self._fault

    # --- events -------------------------------------------------------------------------------
    def on_vision(self, frame_stamp_ns: int, beam_valid: bool, beam_mm, beam_reason: str | None = None,
                  tip_mm_or_None=None) -> None:
        """One vision result, stamped with its frame. Older-than-latest results are dropped."""
        frame_stamp_ns = int(frame_stamp_ns)
        if self._frame_stamp is not None and frame_stamp_ns <= self._frame_stamp:
            self.out_of_order_frames += 1
            return
        beam = None
        if beam_valid and beam_mm is not None:
            beam = np.asarray(beam_mm, dtype=float).reshape(-1)
            if beam.shape != (3,) or not np.all(np.isfinite(beam)):
                beam = None
        self._frame_stamp = frame_stamp_ns
        self._frame_valid = beam is not None
        self._frame_reason = None if beam is not None else (beam_reason or "invalid")
        if beam is not None:
            self._valid_frame = (frame_stamp_ns, beam)
            self.estimator.update(frame_stamp_ns, beam)
        if tip_mm_or_None is not None:
            self._tip_discrepancy_um = self._tip_gap_um(frame_stamp_ns, tip_mm_or_None)

    def _tip_gap_um(self, stamp_ns: int, vision_tip) -> float | None:
        if not self._tips:
            return None
        stamps = [s for s, _ in self._tips]
        i = min(bisect.bisect_left(stamps, stamp_ns), len(stamps) - 1)
        if i > 0 and abs(stamps[i - 1] - stamp_ns) < abs(stamps[i] - stamp_ns):
            i -= 1
        return float(np.linalg.norm(np.asarray(vision_tip, dtype=float) - self._tips[i][1]) * 1e3)

    def on_tracker(self, stamp_ns: int, T_4x4, healthy: bool) -> None:
        """The eye's rigid transform since the plan. A malformed transform counts as unhealthy."""
        T = np.asarray(T_4x4, dtype=float)
        ok = T.shape == (4, 4) and _is_rigid(T)
        if ok:
            self._T = T.copy()
        self._tracker_healthy = bool(healthy) and ok
        self._tracker_stamp_ns = int(stamp_ns)

    def on_laser_event(self, stamp_ns: int, target_id: int, burn_id=None, fired: bool = True, pulse_ns: int = 0,
                       refusals=()) -> None:
        """The device's answer to a fire command.

        fired: the burn for target_id is made; mark it burnt and, if it answers our fire, move on once the
        pulse (pulse_ns from stamp_ns) is over, so the beam does not drag during it.
        not fired: the device refused (its reasons are counted in device_refusal_counts); seek again on
        the same target.
        """
        p = self._program
        if not isinstance(p, Treat):
            self.unexpected_laser_events += 1
            return
        target_id = int(target_id)
        pend = self._pending
        if not fired:
            for r in refusals:
                self.device_refusal_counts[str(r)] = self.device_refusal_counts.get(str(r), 0) + 1
            if pend is not None and pend["target_id"] == target_id:
                self._pending = None
                self._trigger.next_target(int(stamp_ns))
            else:
                self.unexpected_laser_events += 1
            return
        if target_id in p.target_ids:
            self._burnt.add(target_id)
        if pend is not None and pend["target_id"] == target_id:
            self.burns.append(BurnRecord(pend["shot_id"], target_id, pend["index"], burn_id, pend["stamp_ns"],
                                         int(stamp_ns), pend["err_um"], pend["meas_um"]))
            self._pending = None
            self._hold_until_ns = int(stamp_ns) + int(pulse_ns)
            self._advance(int(stamp_ns))
        elif pend is None and self._idx is not None and target_id == p.target_ids[self._idx]:
            self.unexpected_laser_events += 1  # burnt without our fire command: don't fire on it again
            self._advance(int(stamp_ns))
        else:
            self.unexpected_laser_events += 1

    def _advance(self, stamp_ns: int) -> None:
        p = self._program
        nxt = self._idx + 1 if self._idx is not None else 0
        while nxt < len(p.target_ids) and p.target_ids[nxt] in self._burnt:
            nxt += 1
        self._prev_e = None
        if nxt >= len(p.target_ids):
            self._done = True
            self._trigger.finish()
            return
        self._idx = nxt
        self._trigger.next_target(stamp_ns)

    def on_pose(self, stamp_ns: int, platform_p_mm, platform_R, handle_p_mm=None, handle_R=None) -> TickOutput:
        """One ASAP tick: update the beam estimate, return the goal command and maybe a fire request.

        The handle pose is accepted for the node's sake and not used: the manipulator's workspace limit
        is the device's to enforce (max_goal_lead_mm keeps the servo from winding up against it)."""
        stamp_ns = int(stamp_ns)
        p = np.asarray(platform_p_mm, dtype=float).reshape(-1)
        R = np.asarray(platform_R, dtype=float)
        if p.shape != (3,) or R.shape != (3, 3):
            raise ValueError(f"on_pose: expected p (3,) and R (3, 3), got {p.shape} and {R.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            self.bad_poses += 1  # a broken pose must neither move the tool nor fire
            return TickOutput(None, None)
        self._now = stamp_ns
        tip = tip_from_pose(p, R, self._offset)
        self._tip = tip
        self._tips.append((stamp_ns, tip))
        while self._tips and self._tips[0][0] < stamp_ns - self.config["pose_history_s"] * 1e9:
            self._tips.popleft()
        plane = self._plane()
        if plane is not None:
            self.estimator.set_normal(plane.normal)
            est = self.estimator.predict(stamp_ns, beam_from_pose(p, R, self._offset, plane))
            try:
                self._d_tip = intersect_probe_with_plane(p, tip, plane.normal, plane.point_mm)[1]
            except NoIntersection:
                self._d_tip = None
        else:
            est, self._d_tip = None, None

        prog = self._program
        if prog is None:
            self._goal_mode = None
            return TickOutput(None, None)
        if self._paused_ns is not None:
            self._err_um = None
            return self._hold_goal(stamp_ns, "paused", getattr(prog, "rcm_mm", None))
        if isinstance(prog, Hold):
            if np.linalg.norm(tip - prog.tip_mm) <= self.config["hold_reached_mm"]:
                self._done = True
            return self._command(stamp_ns, prog.tip_mm, prog.rcm_mm, "hold")
        if isinstance(prog, Trajectory):
            tip_g, rcm_g, done = self._interpolate(prog, (stamp_ns - self._program_start) * 1e-9)
            self._done = self._done or done
            return self._command(stamp_ns, tip_g, rcm_g, "trajectory")
        return self._treat_tick(stamp_ns, prog, tip, est, plane)

    @staticmethod
    def _interpolate(prog: Trajectory, t_s: float):
        wps = prog.waypoints
        if t_s <= wps[0][0]:
            return wps[0][1], wps[0][2], len(wps) == 1
        if t_s >= wps[-1][0]:
            return wps[-1][1], wps[-1][2], True
        times = [w[0] for w in wps]
        i = bisect.bisect_right(times, t_s)
        (t0, a0, r0), (t1, a1, r1) = wps[i - 1], wps[i]
        w = (t_s - t0) / (t1 - t0)
        return (1 - w) * a0 + w * a1, (1 - w) * r0 + w * r1, False

    def _command(self, stamp_ns, tip_g, rcm_g, mode, fire=None) -> TickOutput:
        self._goal_tip = np.asarray(tip_g, dtype=float).copy()
        self._goal_rcm = np.asarray(rcm_g, dtype=float).copy()
        self._goal_mode = mode
        return TickOutput(GoalCommand(stamp_ns, self._goal_tip.copy(), self._goal_rcm.copy(),
                                      self._offset.copy(), mode), fire)

    def _hold_goal(self, stamp_ns, mode, rcm) -> TickOutput:
        if self._goal_tip is None:
            return TickOutput(None, None)
        return self._command(stamp_ns, self._goal_tip, self._goal_rcm if self._goal_rcm is not None else rcm, mode)

    # --- treatment ----------------------------------------------------------------------------
    def _treat_tick(self, stamp_ns: int, prog: Treat, tip, est, plane: Plane) -> TickOutput:
        trig = self._trigger
        if self._done or self._fault is not None:
            self._err_um = None
            return self._hold_goal(stamp_ns, "done", prog.rcm_mm)
        if trig.state == FIRING:
            if stamp_ns - trig.fire_stamp_ns > self.config["laser_event_timeout_s"] * 1e9:
                # No confirmation of the burn: refuse to guess whether it happened; stop treating.
                self._fault = "laser_event_timeout"
                self._pending = None
                trig.finish()
                return self._hold_goal(stamp_ns, "done", prog.rcm_mm)
            return self._hold_goal(stamp_ns, "firing", prog.rcm_mm)
        if self._hold_until_ns is not None and stamp_ns < self._hold_until_ns:
            return self._hold_goal(stamp_ns, "firing", prog.rcm_mm)  # the pulse is still on

        target = self._moved(prog.targets_mm[self._idx : self._idx + 1])[0]
        rcm = prog.rcm_mm
        calibrated = self.estimator.calibrated and est is not None
        self._err_um = float(np.linalg.norm(plane.in_plane(target - est)) * 1e3) if calibrated else None
        self._meas_err_um = None
        frame = None
        if self._valid_frame is not None and calibrated:
            self._meas_err_um = float(np.linalg.norm(plane.in_plane(target - self._valid_frame[1])) * 1e3)
            frame = FrameCheck(self._valid_frame[0], self._meas_err_um)

        goal, mode = self._treat_goal(target, rcm, tip, est, plane, prog.d_lim_mm, stamp_ns)

        fire = None
        poll = trig.poll(stamp_ns, self._err_um, frame)
        if poll.ask:
            cond = self._conditions(stamp_ns, prog, est)
            decision = self.interlock.check(cond)
            if not decision.ok:
                trig.refused(stamp_ns)
            elif poll.fire_if_ok:
                self._shot_id += 1
                target_id = prog.target_ids[self._idx]
                fire = FireRequest(stamp_ns, self._shot_id, target_id, self._idx, target.copy(), cond)
                self._pending = {"shot_id": self._shot_id, "target_id": target_id, "index": self._idx,
                                 "stamp_ns": stamp_ns, "err_um": self._err_um, "meas_um": self._meas_err_um}
                trig.fired(stamp_ns)
            else:
                trig.passed_unconfirmed(stamp_ns)
        return self._command(stamp_ns, goal, rcm, mode, fire)

    def _treat_goal(self, target, rcm, tip, est, plane: Plane, d_lim_mm: float, stamp_ns: int):
        cfg = self.config
        if not self._beam_visible(stamp_ns) or est is None or self._d_tip is None:
            self._prev_e = None
            goal, _ = goal_from_target(target, rcm, d_lim_mm)  # eq. 12 alone
            return goal, "eq12"
        e = plane.in_plane(target - est)
        de = np.zeros(3) if self._prev_e is None else e - self._prev_e
        self._prev_e = e
        base = self._goal_tip if (cfg["pd_base"] == "goal" and self._goal_tip is not None) else tip
        goal = pd_goal(base, e, de, cfg["kp"], cfg["kd"], plane.normal)  # eq. 13
        # Eq. 15 along the candidate goal's own axis through the RCM, so the depth move leaves the beam put.
        goal = depth_corrected_goal(goal, d_lim_mm, self._d_tip, unit(rcm - goal), gain=cfg["kz"])
        goal = tip + _clip_norm(goal - tip, cfg["max_goal_lead_mm"])
        return goal, "servo"

    def _conditions(self, stamp_ns: int, prog: Treat, est) -> il.FireConditions:
        cfg = self.config
        zones = ()
        if prog.avoidance_zones:
            centres = self._moved(np.array([c for c, _ in prog.avoidance_zones]))
            zones = tuple((tuple(float(v) for v in c), r) for c, (_, r) in zip(centres, prog.avoidance_zones))
        plane = self._plane()
        return il.FireConditions(
            stamp_ns=stamp_ns,
            vision_frame_stamp_ns=self._frame_stamp,
            beam_valid=self._frame_valid,
            beam_mm=None if est is None else tuple(float(v) for v in est),
            d_tip_mm=self._d_tip,
            d_lim_mm=prog.d_lim_mm,
            depth_tolerance_mm=float(cfg["depth_tolerance_mm"]),
            tracking=prog.tracking,
            tracker_healthy=self._tracker_ok(stamp_ns),
            target_id=prog.target_ids[self._idx],
            plan_target_ids=prog.target_ids,
            burnt_target_ids=tuple(sorted(self._burnt)),
            avoidance_zones=zones,
            plane_normal=None if plane is None else tuple(float(v) for v in plane.normal),
            phase=self._phase,
            operator_enable=self._operator_enable,
            vision_stale_after_ns=int(round(cfg["vision_stale_after_s"] * 1e9)),
        )

    # --- publishing ---------------------------------------------------------------------------
    def state(self) -> ControllerState:
        p = self._program
        name = {Hold: "hold", Trajectory: "trajectory", Treat: "treat"}.get(type(p), "none")
        treat = isinstance(p, Treat)
        trig = self._trigger
        bias = self.estimator.bias_mm(self._now) if self.estimator.calibrated else None
        return ControllerState(
            stamp_ns=self._now,
            program=name,
            program_done=self._done,
            progress=self.progress,
            fault=self._fault,
            goal_mode=self._goal_mode,
            target_index=self._idx if treat and not self._done else None,
            target_id=p.target_ids[self._idx] if treat and not self._done and self._idx is not None else None,
            beam_error_um=self._err_um if treat else None,
            measured_error_um=self._meas_err_um if treat else None,
            d_tip_mm=self._d_tip,
            armed=bool(trig is not None and trig.armed),
            trigger_state=None if trig is None else trig.state,
            beam_visible=self._now is not None and self._beam_visible(self._now),
            bias_um=None if bias is None else float(np.linalg.norm(bias) * 1e3),
            bias_sigma_um=None if bias is None else self.estimator.bias_sigma_mm() * 1e3,
            refusal_counts=dict(self.interlock.counts),
            disarm_count=0 if trig is None else trig.disarm_count,
            burns_done=len(self._burnt & set(p.target_ids)) if treat else 0,
            burns_planned=len(p.target_ids) if treat else 0,
            tip_discrepancy_um=self._tip_discrepancy_um,
            unexpected_laser_events=self.unexpected_laser_events,
            device_refusal_counts=dict(self.device_refusal_counts),
        )
