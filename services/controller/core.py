"""The controller: goal commands at the pose rate and the fire decision (paper section II.D, Fig. 3).

Pure and event-driven: every input carries the device's stamp and nothing reads a wall clock, so the same
event sequence gives the same outputs. The Zenoh node (node.py) only feeds events in and publishes what
comes out. What the inputs say of the rig now (offset, plane, eye transform, latest pose and frame, the
beam estimate) is kept in inputs.py; the programs and their checks are programs.py.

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

import numpy as np

from . import interlock as il
from .burn_offset import BurnOffset
from .config import ALGORITHMS, checked_config
from .inputs import Inputs
from .outputs import BurnRecord, ControllerState, FireRequest, GoalCommand, TickOutput
from .programs import Hold, Trajectory, Treat, checked, interpolate
from .servo import AimServo, Approach, Plane, depth_corrected_goal, goal_from_target, pd_goal, unit
from .trigger import FIRING, FrameCheck, Trigger

TREAT_PHASE = il.TREAT_PHASE


def _clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= max_norm else v * (max_norm / n)


class Controller:
    def __init__(self, config: dict | None = None, algorithms: dict | None = None):
        """config: DEFAULT_CONFIG's keys; algorithms: name -> keys it changes, over config.ALGORITHMS."""
        cfg = checked_config(config)
        self.base_config = dict(config or {})
        self.algorithms = {k: dict(v) for k, v in ALGORITHMS.items()}
        for name, over in (algorithms or {}).items():
            self.algorithms.setdefault(str(name), {}).update(over or {})
        for name, over in self.algorithms.items():
            checked_config({**self.base_config, **over})   # a bad key fails here, not at a treatment
        self.algorithm = "micron"
        self.config = cfg
        self.inputs = Inputs(cfg)
        self.interlock = il.Interlock()
        self._phase = "idle"
        self._operator_enable = False
        # program
        self._program = None
        self._program_start: int | None = None
        self._paused_ns: int | None = None   # device stamp the running program was paused at
        self._done = False
        self._finish_ns: int | None = None   # every target burnt: done once the last pulse is over
        self._fault: str | None = None
        self._goal_tip: np.ndarray | None = None
        self._goal_rcm: np.ndarray | None = None
        self._goal_mode: str | None = None
        self._prev_e: np.ndarray | None = None
        self._approach = Approach()   # the paper's transit to a new target on eq. 12 (config approach_eq12)
        self._aim = AimServo.from_config(cfg)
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
        self.burn_offset = BurnOffset(self.config["burn_offset_max_mm"])   # treatment vs aiming beam

    @property
    def estimator(self):
        """The beam estimate now (kalman.BeamEstimator or, for the paper's, kalman.VisionBeamFilter)."""
        return self.inputs.estimator

    # --- settings -----------------------------------------------------------------------------
    def set_algorithm(self, name: str) -> None:
        """Run the next programs as `name` (config.ALGORITHMS): the configuration with that algorithm's
        keys over it. A change of estimate forgets the old one's state (set_calibration would, too)."""
        if name not in self.algorithms:
            raise ValueError(f"unknown algorithm {name!r}; known: {sorted(self.algorithms)}")
        if name == self.algorithm:
            return
        cfg = checked_config({**self.base_config, **self.algorithms[name]})
        self.algorithm, self.config = name, cfg
        self.inputs.configure(cfg)
        self._aim = AimServo.from_config(cfg)

    def set_calibration(self, offset_mm, image_lag_s: float = 0.0) -> None:
        """New tool offset (eq. 3) and image lag: the learnt bias belonged to the old ones, so it is forgotten."""
        self.inputs.set_calibration(offset_mm, image_lag_s)

    def set_plane(self, normal, point_mm) -> None:
        """The reconstructed plane at plan time (tracking moves it with the eye)."""
        self.inputs.set_plane(normal, point_mm)

    def set_phase(self, phase: str) -> None:
        self._phase = str(phase)

    def set_operator_enable(self, enabled: bool) -> None:
        self._operator_enable = bool(enabled)

    @property
    def offset_mm(self) -> np.ndarray:
        return self.inputs.offset.copy()

    @property
    def phase(self) -> str:
        return self._phase

    @property
    def tip_mm(self) -> np.ndarray | None:
        """The latest ASAP tip (p + R @ calibrated offset)."""
        return None if self.inputs.tip is None else self.inputs.tip.copy()

    @property
    def beam_mm(self) -> np.ndarray | None:
        """The latest beam estimate (geometry + filtered bias)."""
        return self.estimator.estimate_mm

    @property
    def out_of_order_frames(self) -> int:
        return self.inputs.out_of_order_frames

    @property
    def bad_poses(self) -> int:
        return self.inputs.bad_poses

    @property
    def burnt_ids(self) -> list[int]:
        return sorted(self._burnt)

    # --- geometry now -------------------------------------------------------------------------
    def _tracking(self) -> bool:
        return isinstance(self._program, Treat) and self._program.tracking

    def _plane(self) -> Plane | None:
        return self.inputs.plane(self._tracking())

    def _moved(self, pts: np.ndarray) -> np.ndarray:
        return self.inputs.moved(pts, self._tracking())

    def _tracker_ok(self, now: int) -> bool:
        return self.inputs.tracker_ok(now)

    # --- programs -----------------------------------------------------------------------------
    def start_program(self, program, stamp_ns: int) -> None:
        stamp_ns = int(stamp_ns)
        program = checked(program, self.config, self.inputs.plan_plane is not None)
        self._program = program
        self._program_start = stamp_ns
        self._paused_ns = None
        self._done = False
        self._finish_ns = None
        self._fault = None
        self._prev_e = None
        self._pending = None
        self._trigger = None
        self._idx = None
        self._hold_until_ns = None
        self._err_um = self._meas_err_um = None
        if self._aim is not None:
            self._aim.reset()
        if isinstance(program, Treat):
            self._burnt = set()
            self.burns = []
            self.burn_offset = BurnOffset(self.config["burn_offset_max_mm"])
            self._trigger = Trigger(program.threshold_um, program.mode, program.rate_hz,
                                    ask_period_ns=int(self.config["ask_period_s"] * 1e9))
            self._trigger.start(stamp_ns)
            self._idx = 0
            self._approach.start(self.config["approach_eq12"])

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
            if self.inputs.now is None:
                return 0.0
            t_end = p.waypoints[-1][0]
            t = (self.inputs.now - self._program_start) * 1e-9
            return 1.0 if t_end <= 0 else float(np.clip(t / t_end, 0.0, 1.0))
        return 1.0 if self._done else 0.0

    @property
    def fault(self) -> str | None:
        return self._fault

    # --- events -------------------------------------------------------------------------------
    def on_vision(self, frame_stamp_ns: int, beam_valid: bool, beam_mm, beam_reason: str | None = None,
                  tip_mm_or_None=None) -> None:
        """One vision result, stamped with its frame. Older-than-latest results are dropped."""
        self.inputs.on_vision(frame_stamp_ns, beam_valid, beam_mm, beam_reason, tip_mm_or_None)

    def on_burn_seen(self, target_id: int, burn_mm) -> bool:
        """A burn vision found after its pulse (burn_offset.py); True if it was learnt from."""
        if not self.config["learn_burn_offset"]:
            return False
        return self.burn_offset.on_burn_seen(target_id, burn_mm, self.inputs.plan_plane)

    def on_tracker(self, stamp_ns: int, T_4x4, healthy: bool) -> None:
        """The eye's rigid transform since the plan. A malformed transform counts as unhealthy."""
        self.inputs.on_tracker(stamp_ns, T_4x4, healthy)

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
            self.burn_offset.pulse(target_id, int(stamp_ns), int(stamp_ns) + int(pulse_ns))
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
            # done when the last pulse has ended, not when it began: the probe holds till then (a move
            # would smear the burn), and in lockstep nothing ticks after a program is done, so a burn
            # still being laid down would never be finished
            self._finish_ns = max(stamp_ns, self._hold_until_ns or stamp_ns)
            self._trigger.finish()
            return
        self._idx = nxt
        self._approach.start(self.config["approach_eq12"])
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
        got = self.inputs.on_pose(stamp_ns, p, R, self._tracking())
        if got is None:
            return TickOutput(None, None)
        tip, est, plane = got
        if est is not None and self.config["learn_burn_offset"]:
            self.burn_offset.on_estimate(stamp_ns, est)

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
            tip_g, rcm_g, done = interpolate(prog, (stamp_ns - self._program_start) * 1e-9)
            self._done = self._done or done
            return self._command(stamp_ns, tip_g, rcm_g, "trajectory")
        return self._treat_tick(stamp_ns, prog, tip, est, plane)

    def _command(self, stamp_ns, tip_g, rcm_g, mode, fire=None) -> TickOutput:
        self._goal_tip = np.asarray(tip_g, dtype=float).copy()
        self._goal_rcm = np.asarray(rcm_g, dtype=float).copy()
        self._goal_mode = mode
        return TickOutput(GoalCommand(stamp_ns, self._goal_tip.copy(), self._goal_rcm.copy(),
                                      self.inputs.offset.copy(), mode), fire)

    def _hold_goal(self, stamp_ns, mode, rcm) -> TickOutput:
        if self._goal_tip is None:
            return TickOutput(None, None)
        return self._command(stamp_ns, self._goal_tip, self._goal_rcm if self._goal_rcm is not None else rcm, mode)

    # --- treatment ----------------------------------------------------------------------------
    def _treat_tick(self, stamp_ns: int, prog: Treat, tip, est, plane: Plane) -> TickOutput:
        trig = self._trigger
        if self._finish_ns is not None and stamp_ns >= self._finish_ns:
            self._done = True
        if self._done or self._fault is not None:
            self._err_um = None
            return self._hold_goal(stamp_ns, "done", prog.rcm_mm)
        if self._finish_ns is not None:
            self._err_um = None
            return self._hold_goal(stamp_ns, "firing", prog.rcm_mm)   # the last pulse is still on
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
        if self.config["learn_burn_offset"]:
            target = target - self.burn_offset.offset_mm   # aim the aiming beam so the treatment beam hits
        rcm = prog.rcm_mm
        calibrated = self.estimator.calibrated and est is not None
        self._err_um = float(np.linalg.norm(plane.in_plane(target - est)) * 1e3) if calibrated else None
        self._meas_err_um = None
        frame = None
        if self.inputs.valid_frame is not None and calibrated:
            self._meas_err_um = float(np.linalg.norm(plane.in_plane(target - self.inputs.valid_frame[1])) * 1e3)
            moved_mm = self.inputs.moved_since_frame_mm(stamp_ns, plane.normal) if self.config["confirm_with_motion"] else 0
            frame = FrameCheck(self.inputs.valid_frame[0], self._meas_err_um + moved_mm * 1e3)

        goal, mode = self._treat_goal(target, rcm, tip, est, plane, prog.d_lim_mm, stamp_ns)

        fire = None
        poll = trig.poll(stamp_ns, None if self._approach.active else self._err_um, frame)   # no shot in transit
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
        if self._approach.active:   # eq. 12's goal is sent; visual servoing once the tip is there (servo.Approach)
            goal = self._approach.goal(stamp_ns, target, rcm, d_lim_mm, tip, cfg["hold_reached_mm"], self.inputs.valid_frame)
            if not self._approach.active:
                self.inputs.restart_estimate()   # from that frame: a commanded stop is no constant velocity
            return goal, "eq12"
        visible = self.inputs.beam_visible(stamp_ns) and est is not None and self.inputs.d_tip is not None
        if self._aim is not None:
            if visible:
                self._aim.update(stamp_ns, target, rcm, d_lim_mm, plane, tip, est, self.inputs.d_tip)
            else:
                self._aim.hold(stamp_ns, tip)
            goal = tip + _clip_norm(self._aim.goal(target, rcm, d_lim_mm) - tip, cfg["max_goal_lead_mm"])
            self._aim.commanded(goal)
            return goal, "servo" if visible else "eq12"
        if not visible:
            self._prev_e = None
            goal, _ = goal_from_target(target, rcm, d_lim_mm)  # eq. 12 alone
            return goal, "eq12"
        e = plane.in_plane(target - est)
        de = np.zeros(3) if self._prev_e is None else e - self._prev_e
        self._prev_e = e
        base = self._goal_tip if (cfg["pd_base"] == "goal" and self._goal_tip is not None) else tip
        goal = pd_goal(base, e, de, cfg["kp"], cfg["kd"], plane.normal)  # eq. 13
        # Eq. 15 along the candidate goal's own axis through the RCM, so the depth move leaves the beam put
        # ("goal"), or along eq. 12's n_tool, RCM to target, as the paper writes it ("target").
        n_tool = unit(rcm - goal) if cfg["depth_axis"] == "goal" else unit(rcm - target)
        goal = depth_corrected_goal(goal, d_lim_mm, self.inputs.d_tip, n_tool, gain=cfg["kz"])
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
            vision_frame_stamp_ns=self.inputs.frame_stamp,
            beam_valid=self.inputs.frame_valid,
            beam_mm=None if est is None else tuple(float(v) for v in est),
            d_tip_mm=self.inputs.d_tip,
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
        bias = self.estimator.bias_mm(self.inputs.now) if self.estimator.calibrated else None
        return ControllerState(
            stamp_ns=self.inputs.now,
            program=name,
            program_done=self._done,
            progress=self.progress,
            fault=self._fault,
            goal_mode=self._goal_mode,
            target_index=self._idx if treat and not self._done else None,
            target_id=p.target_ids[self._idx] if treat and not self._done and self._idx is not None else None,
            beam_error_um=self._err_um if treat else None,
            measured_error_um=self._meas_err_um if treat else None,
            d_tip_mm=self.inputs.d_tip,
            armed=bool(trig is not None and trig.armed),
            trigger_state=None if trig is None else trig.state,
            beam_visible=self.inputs.now is not None and self.inputs.beam_visible(self.inputs.now),
            bias_um=None if bias is None else float(np.linalg.norm(bias) * 1e3),
            bias_sigma_um=None if bias is None else self.estimator.bias_sigma_mm() * 1e3,
            refusal_counts=dict(self.interlock.counts),
            disarm_count=0 if trig is None else trig.disarm_count,
            burns_done=len(self._burnt & set(p.target_ids)) if treat else 0,
            burns_planned=len(p.target_ids) if treat else 0,
            tip_discrepancy_um=self.inputs.tip_discrepancy_um,
            unexpected_laser_events=self.unexpected_laser_events,
            device_refusal_counts=dict(self.device_refusal_counts),
        )
