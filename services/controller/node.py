"""Controller node: feeds poses, vision, tracker and programs to the core; publishes goals and fires.

In accelerated mode (poses flagged `lockstep`) the node makes the run deterministic: a vision result
for the frame triggered at stamp f is applied at the first tick >= f + vision_latency (the latency a
real pipeline has, modelled in device time), and the node waits for that result before answering the
tick. With no program to run, it waits for one, so the simulated world pauses between phases.

Every tick is answered, whatever fails while handling it: a failure stops the program, releases the
arm request, and the fault goes out on `controller/state` (a silent controller would freeze lockstep).
While a treat program runs the node renews its arm request (`device/cmd/arm`) every ARM_RENEW_NS of
device time; the device's lease lapses 50 ms after the last one.

Hosted (MICRON_CONTROLLER_IN_DEVICE=1, services/device/node.py): the same node in the simulator's
process. The device hands it its poses and laser events itself, in the order it publishes them, and its
commands reach the device through the node's loopback as well as the keys. While a lockstep tick waits,
`on_wait` lets the device handle its own messages.
"""
from __future__ import annotations

import argparse
import logging
import time
from collections import deque
from pathlib import Path
from typing import Callable

import numpy as np
import yaml
import zenoh
from scipy.spatial.transform import Rotation

from protocol import messages as m
from protocol.rig import NOMINAL_TIP_OFFSET_MM
from services.controller.core import Controller
from services.controller.programs import Hold, Trajectory, Treat
from services.node import Node, serve

log = logging.getLogger("micron.controller")
CONFIG = Path(__file__).resolve().parents[2] / "configs" / "controller.yaml"
ARM_RENEW_NS = 20_000_000
# the most a real-time tick may lag the newest pose: with a renewal every ARM_RENEW_NS, the arm lease
# (50 ms) holds through it
POSE_KEEP_NS = 20_000_000


def load_config(path: Path = CONFIG) -> dict:
    return yaml.safe_load(path.read_text()) or {}


def to_program(msg: m.ControllerProgram):
    if msg.kind == "hold":
        if len(msg.waypoints) != 1:    # the decoder refuses it; a program built in-process may not be checked
            raise ValueError(f"a hold program holds one waypoint, got {len(msg.waypoints)}")
        w = msg.waypoints[0]
        return Hold(w.tip_mm, w.rcm_mm)
    if msg.kind == "trajectory":
        return Trajectory(tuple((w.t_s, w.tip_mm, w.rcm_mm) for w in msg.waypoints))
    if msg.kind == "treat":
        return Treat(targets_mm=msg.targets_mm, target_ids=tuple(int(i) for i in msg.target_ids),
                       threshold_um=msg.threshold_um, d_lim_mm=msg.d_lim_mm, rcm_mm=msg.rcm_mm, mode=msg.mode,
                       rate_hz=msg.rate_hz, avoidance_zones=tuple((z.center_mm, z.radius_mm) for z in msg.zones),
                       tracking=msg.tracking)
    return None  # stop


class ControllerNode:
    def __init__(self, node: Node, config: dict, hosted: bool = False):
        """hosted: run inside the device's process, which hands it the device's poses and laser events
        itself, in the order it publishes them, and calls on_wait while a lockstep tick waits."""
        self.node = node
        self.on_wait: Callable[[], bool] | None = None   # hosted: False once the wait is moot (a reset, a stop)
        self.abandoned = False
        self.core_config = config.get("controller", {})
        self.algorithms = config.get("algorithms", {})   # over services.controller.config.ALGORITHMS
        ncfg = config.get("node", {})
        self.latency_ns = int(ncfg.get("vision_latency_ms", 20.0) * 1e6)
        self.state_every = int(ncfg.get("state_every_ticks", 20))
        self.wait_warn_s = float(ncfg.get("wait_warn_s", 30.0))
        self.result_timeout_s = float(ncfg.get("result_timeout_s", 20.0))
        self.present: set[str] = set()
        self.deferred: deque = deque()        # poses that arrived during a wait (a world reset)
        self.run_id: int | None = None        # the device clock's current run (AsapPose.run_id)
        self.ended_runs: deque = deque(maxlen=64)  # runs left behind: their late poses and programs are dropped
        self._pose = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
        self._reset_world()
        if not hosted:
            # in real time, poses more than POSE_KEEP_NS behind the last to arrive (this process starved of
            # CPU) are dropped: working through them left the laser's events, and every shot, as far behind
            # (a fault at 0.5 s). Lockstep poses are each handled: the device waits for their answers.
            node.subscribe("device/asap/pose", self.on_pose, droppable=lambda p: None if p.lockstep else p.stamp_ns,
                           keep_ns=POSE_KEEP_NS)
            node.subscribe("device/laser/event", self.on_laser)
        node.subscribe("vision/result", self.on_vision)
        node.subscribe("tracker/pose", self.on_tracker)
        node.subscribe("vision/calibration", lambda c: self.calibrations.__setitem__(c.calibration_id, c))
        node.subscribe("vision/surface", lambda s: self.surfaces.__setitem__(s.surface_id, s))
        node.subscribe("controller/cmd", self.on_program)
        node.subscribe("session/state", lambda s: self.core.set_phase(s.phase))
        # the operator's enable is live: it travels in the session's permit, which the device checks too
        node.subscribe("device/cmd/permit", self.on_permit)
        self.permit_enable = False
        self.node_fault = ""
        node.liveliness_token("lockstep/controller")
        prefix = node.key("lockstep/")
        node.watch_liveliness("lockstep/*", lambda s: self._token(s, prefix))

    def _reset_world(self) -> None:
        """A new device clock (a simulator reset): nothing of the old run carries over."""
        phase = getattr(self, "core", None) and self.core.phase
        self.core = Controller(self.core_config, self.algorithms)
        if phase:
            self.core.set_phase(phase)
        self.calibrations: dict[int, m.Calibration] = getattr(self, "calibrations", {})
        self.surfaces: dict[int, m.Surface] = getattr(self, "surfaces", {})
        self.last_stamp = -1
        self.last_frame_seq = -1
        self.frames: deque = deque()          # (seq, stamp) triggered, result not yet applied
        self.vision: dict[int, m.VisionResult] = {}
        self.tracker: dict[int, m.TrackerPose] = {}
        self.last_tracker_seq = -1
        self.program_msg: m.ControllerProgram | None = None
        # programs sent for the new world may arrive before its first pose: they are kept
        self.queued: deque = getattr(self, "queued", deque())
        self.ticks = 0
        self.pending_fire: m.LaserFire | None = None   # decided between answer ticks, sent at the next
        self.sent_this_tick = 0
        self.last_goal = None
        self.arm_sent_ns: int | None = None    # stamp of the last arm request sent (None: released)

    def _token(self, sample: zenoh.Sample, prefix: str) -> None:
        name = str(sample.key_expr)[len(prefix):]
        (self.present.add if sample.kind == zenoh.SampleKind.PUT else self.present.discard)(name)

    # ------------------------------------------------------------ inputs
    def on_vision(self, msg: m.VisionResult) -> None:
        self.vision[msg.seq] = msg

    def on_tracker(self, msg: m.TrackerPose) -> None:
        self.tracker[msg.seq] = msg

    def on_laser(self, ev: m.LaserEvent) -> None:
        self.core.on_laser_event(ev.stamp_ns, ev.target_id, ev.burn_id, fired=ev.fired, pulse_ns=ev.pulse_ns,
                                 refusals=tuple(ev.refusals))
        self.publish_state(force=True)

    def on_program(self, msg: m.ControllerProgram) -> None:
        if msg.run_id in self.ended_runs:
            log.warning("controller: program %d is for run %d, which has ended: dropped", msg.program_id, msg.run_id)
            return
        self.queued.append(msg)

    def _for_this_run(self, msg: m.ControllerProgram) -> bool:
        """A program sent for a run starts on that run's poses only: one that comes before its run's
        first pose waits for it, instead of starting on the old run and being lost with it."""
        return msg.run_id == -1 or msg.run_id == self.run_id

    def _new_run(self, pose: m.AsapPose) -> None:
        if self.run_id is not None and self.run_id not in (-1, pose.run_id):
            self.ended_runs.append(self.run_id)
        self.run_id = pose.run_id
        self.queued = deque(p for p in self.queued if p.run_id in (-1, pose.run_id))

    def on_permit(self, msg: m.SessionPermit) -> None:
        self.permit_enable = bool(msg.permitted and msg.operator_enable)
        program = self.program_msg
        self.core.set_operator_enable(self.permit_enable and program is not None and program.operator_enable)

    # ------------------------------------------------------------ waiting (lockstep only)
    def pump(self, until, what: str, timeout_s: float | None = None) -> bool:
        """Dispatch other messages until `until()` holds. A pose cannot come while the device waits for
        this tick's answer, unless the world was reset: then this tick is moot and the wait ends.
        With timeout_s, False once that much wall time passed."""
        t0 = last_warn = time.monotonic()
        while not until():
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                return False
            item = self.node.next_event(0.05)
            if self.node.stop_event.is_set():
                return False
            if item is not None and isinstance(item[1], m.AsapPose):
                self.deferred.append(item[1])
                return False
            if item is not None:
                self.node.dispatch(item)
            elif time.monotonic() - last_warn > self.wait_warn_s:
                last_warn = time.monotonic()
                log.info("controller: waiting %.0f s for %s", last_warn - t0, what)
            if self.on_wait is not None and not self.on_wait():
                self.abandoned = True
                return False
        return True

    def _program_ready(self, msg: m.ControllerProgram) -> bool:
        return ((msg.calibration_id < 0 or msg.calibration_id in self.calibrations)
                and (msg.surface_id < 0 or msg.surface_id in self.surfaces))

    def _startable(self) -> bool:
        return bool(self.queued) and self._for_this_run(self.queued[0])

    def _idle(self) -> bool:
        return self.program_msg is None or self.program_msg.kind == "stop" or self.core.program_done \
            or self.core.fault is not None

    # ------------------------------------------------------------ the tick
    def on_pose(self, pose: m.AsapPose) -> None:
        self.deferred.append(pose)
        while self.deferred:
            p = self.deferred.popleft()
            self.answered = False
            self.abandoned = False
            try:
                self.tick(p)
            except Exception as exc:   # a bug or a message that makes no sense: stop, say so, still answer
                self.fail(p, f"{type(exc).__name__}: {exc}")

    def fail(self, pose: m.AsapPose, why: str) -> None:
        log.exception("controller: tick %d failed: %s", pose.stamp_ns, why)
        self.node_fault = why
        self.node.last_error = f"tick {pose.stamp_ns}: {why}"
        self.node.stats["tick_errors"] = self.node.stats.get("tick_errors", 0) + 1
        self.pending_fire = None
        try:
            self.core.stop_program()
        except Exception:
            pass
        if pose.answer or not pose.lockstep:
            if self.arm_sent_ns is not None:
                self.send("device/cmd/arm", m.ArmRequest(stamp_ns=pose.stamp_ns, armed=False, program_id=-1))
                self.arm_sent_ns = None
            if not self.answered:
                sent, self.sent_this_tick = self.sent_this_tick, 0
                self.node.publish("device/cmd/goal", m.Goal(stamp_ns=pose.stamp_ns, tip_mm=np.zeros(3),
                                                           rcm_mm=np.zeros(3), offset_mm=np.array(NOMINAL_TIP_OFFSET_MM),
                                                           hold=True, commands=sent))
        try:
            self.publish_state(force=True)
        except Exception:
            log.exception("controller: state not published")

    def tick(self, pose: m.AsapPose) -> None:
        if pose.run_id in self.ended_runs:
            return   # a late pose of a run that has ended: not this clock's
        if self.run_id is None:
            self._new_run(pose)
        elif pose.run_id != self.run_id or pose.stamp_ns <= self.last_stamp:
            # a new run: the simulator's reset names it; a device without runs restarts its clock
            log.info("controller: new run %d (clock %d -> %d)", pose.run_id, self.last_stamp, pose.stamp_ns)
            self._reset_world()
            self._new_run(pose)
        self.last_stamp = pose.stamp_ns
        if pose.frame_seq > self.last_frame_seq:
            self.frames.append((pose.frame_seq, pose.frame_stamp_ns))
            self.last_frame_seq = pose.frame_seq
        lockstep = pose.lockstep
        # In lockstep the device waits only on `answer` ticks: programs start and commands leave only
        # there, so when they take effect does not depend on how fast this process runs.
        may_act = pose.answer or not lockstep
        if may_act and lockstep and self._idle() and not self._startable():
            if not self.pump(self._startable, "the next program"):
                return
        if may_act and self._startable():
            if lockstep and not self._program_ready(self.queued[0]):
                if not self.pump(lambda: self._program_ready(self.queued[0]), "the program's calibration/surface",
                                 self.result_timeout_s):
                    if self.node.stop_event.is_set() or self.deferred or self.abandoned:
                        return     # stopping, or a world reset came while waiting: this tick is moot
                    bad = self.queued.popleft()
                    raise ValueError(f"program {bad.program_id}: calibration {bad.calibration_id} / surface "
                                     f"{bad.surface_id} never arrived")
            if self._program_ready(self.queued[0]):
                self.start(self.queued[0], pose.stamp_ns)
        self.apply_results(pose.stamp_ns, lockstep)
        R = Rotation.from_quat(pose.platform_q_xyzw).as_matrix()
        out = self.core.on_pose(pose.stamp_ns, pose.platform_p_mm, R, pose.handle_p_mm,
                                Rotation.from_quat(pose.handle_q_xyzw).as_matrix())
        if out.fire is not None:
            st = self.core.state()
            self.pending_fire = m.LaserFire(
                stamp_ns=pose.stamp_ns, shot_id=out.fire.shot_id, target_id=out.fire.target_id,
                beam_error_um=float(st.beam_error_um if st.beam_error_um is not None else -1.0))
        if out.goal is not None:
            self.last_goal = out.goal
        self._axis = R @ self.core.offset_mm / np.linalg.norm(self.core.offset_mm)
        self._pose = (pose.platform_p_mm, pose.platform_q_xyzw)
        if not may_act:
            return
        self.renew_arm(pose.stamp_ns)
        if self.pending_fire is not None:
            self.pending_fire.stamp_ns = pose.stamp_ns   # it goes with this answer
            self.send("device/cmd/laser", self.pending_fire)
            self.pending_fire = None
        g, self.last_goal = self.last_goal, None
        sent, self.sent_this_tick = self.sent_this_tick, 0
        if g is None:
            self.node.publish("device/cmd/goal", m.Goal(stamp_ns=pose.stamp_ns, tip_mm=np.zeros(3), rcm_mm=np.zeros(3),
                                                       offset_mm=self.core.offset_mm, hold=True, commands=sent))
        else:
            self.node.publish("device/cmd/goal", m.Goal(stamp_ns=pose.stamp_ns, tip_mm=g.tip_mm, rcm_mm=g.rcm_mm,
                                                       offset_mm=g.offset_mm, hold=False, commands=sent))
        self.answered = True
        self.ticks += 1
        self.publish_state(force=self.ticks % self.state_every == 0 or self.core.program_done)

    def apply_results(self, now_ns: int, lockstep: bool) -> None:
        if not lockstep:
            self._apply_as_they_come()
            return
        tracking = self.program_msg is not None and self.program_msg.tracking
        while self.frames:
            seq, stamp = self.frames[0]
            if stamp + self.latency_ns > now_ns:
                break
            need_tracker = tracking and "tracker" in self.present
            deadline = time.monotonic() + self.result_timeout_s

            def arrived() -> bool:
                v = "vision" not in self.present or seq in self.vision or self._superseded(self.vision, seq)
                t = not need_tracker or seq in self.tracker or self._superseded(self.tracker, seq)
                return (v and t) or time.monotonic() > deadline

            if not self.pump(arrived, f"vision/tracker result {seq}"):
                return
            if seq not in self.vision or (need_tracker and seq not in self.tracker):
                # a result that never comes (a process died, a message lost) must not stall the run;
                # the frame counts as invalid, so nothing fires on it
                self.node.stats["results_missing"] = self.node.stats.get("results_missing", 0) + 1
            self.frames.popleft()
            v = self.vision.pop(seq, None)
            if v is not None:
                self._apply_vision(v)
            t = self.tracker.pop(seq, None)
            if t is not None:
                self._apply_tracker(t)
        # results for frames we never saw triggered (a late join) are dropped
        for d in (self.vision, self.tracker):
            for k in [k for k in d if k < (self.frames[0][0] if self.frames else self.last_frame_seq + 1) - 60]:
                d.pop(k)

    def _apply_as_they_come(self) -> None:
        """Real time: every result as it arrives, in its own stream's order. Vision and the tracker answer a
        frame at their own pace, and each frame used to be taken when its first result came: the other
        one's then never applied. A frame vision dropped (behind) gets no result, and holds up none."""
        self.frames.clear()
        for seq in sorted(self.vision):
            self._apply_vision(self.vision.pop(seq))     # an older frame than the last applied is ignored
        for seq in sorted(self.tracker):
            t = self.tracker.pop(seq)
            if seq > self.last_tracker_seq:
                self._apply_tracker(t)

    def _apply_vision(self, v: m.VisionResult) -> None:
        self.core.on_vision(v.stamp_ns, v.beam_valid and v.calibrated, v.beam_mm, v.beam_reason,
                            v.tip_mm if v.tip_valid and v.calibrated else None)
        for b in v.burns:       # in the frame's order, so one seed learns the same offsets
            if self.core.on_burn_seen(b.target_id, b.burn_mm):
                self.node.stats["burns_learnt"] = self.node.stats.get("burns_learnt", 0) + 1

    def _apply_tracker(self, t: m.TrackerPose) -> None:
        self.last_tracker_seq = t.seq
        self.core.on_tracker(t.stamp_ns, t.T_3d, t.healthy)

    def wants_arm(self) -> bool:
        msg = self.program_msg
        return (msg is not None and msg.kind == "treat" and not self.core.program_done
                and self.core.fault is None and not self.node_fault and not self.core.paused)

    def renew_arm(self, stamp_ns: int) -> None:
        """The arm request is a lease: renewed while treating, released once when not."""
        if self.wants_arm():
            if self.arm_sent_ns is None or stamp_ns - self.arm_sent_ns >= ARM_RENEW_NS:
                self.send("device/cmd/arm", m.ArmRequest(stamp_ns=stamp_ns, armed=True,
                                                         program_id=self.program_msg.program_id))
                self.arm_sent_ns = stamp_ns
        elif self.arm_sent_ns is not None:
            self.send("device/cmd/arm", m.ArmRequest(stamp_ns=stamp_ns, armed=False,
                                                     program_id=self.program_msg.program_id if self.program_msg else -1))
            self.arm_sent_ns = None

    def send(self, rel: str, msg) -> None:
        """A device command stamped with this tick; the answer says how many went out (lockstep)."""
        self.node.publish(rel, msg)
        self.sent_this_tick += 1

    @staticmethod
    def _superseded(results: dict, seq: int) -> bool:
        """A later frame's result came first: this one was lost (results leave in frame order)."""
        return any(k > seq for k in results)

    def start(self, msg: m.ControllerProgram, stamp_ns: int) -> None:
        self.queued.popleft()
        if msg.kind in ("pause", "resume"):
            # acts on the running program, which stays this state's program (its id, its progress)
            (self.core.pause if msg.kind == "pause" else self.core.resume)(stamp_ns)
            self.publish_state(force=True)
            return
        self.program_msg = msg
        self.node_fault = ""
        if msg.kind == "treat":
            self.core.set_algorithm(msg.algorithm)   # the session's pipeline: its servo and beam estimate
            log.info("controller: treat program %d runs the %s algorithm (pd_base %s, kz %g, beam estimate %s)",
                     msg.program_id, msg.algorithm, self.core.config["pd_base"], self.core.config["kz"],
                     self.core.config["beam_estimate"])
        if msg.calibration_id >= 0:
            cal = self.calibrations[msg.calibration_id]
            self.core.set_calibration(cal.tip_offset_mm, float(cal.image_lag_s))
        if msg.surface_id >= 0:
            s = self.surfaces[msg.surface_id]
            self.core.set_plane(s.normal, s.point_mm)
        self.core.set_operator_enable(msg.operator_enable and self.permit_enable)
        program = to_program(msg)
        # the servo enable travels with the program, so they keep their order; the arm request follows
        # at this tick's answer (renew_arm)
        manual = msg.kind == "treat" and msg.mode == "manual"
        self.send("device/cmd/enable", m.DeviceEnable(stamp_ns=stamp_ns, enabled=program is not None and not manual))
        if manual:
            self.send("device/cmd/operator", m.OperatorTargets(stamp_ns=stamp_ns, targets_mm=msg.targets_mm))
        if program is None:
            self.core.stop_program()
        else:
            try:
                self.core.start_program(program, stamp_ns)
            except (ValueError, TypeError) as exc:
                log.error("controller: program %d refused: %s", msg.program_id, exc)
                self.core.stop_program()
                self.node.last_error = f"program {msg.program_id}: {exc}"
                self.node_fault = f"program {msg.program_id} refused: {exc}"
        self.program_start_ns = stamp_ns
        self.publish_state(force=True)

    # ------------------------------------------------------------ output
    def publish_state(self, force: bool = False) -> None:
        if not force:
            return
        st = self.core.state()
        msg = self.program_msg
        done = bool(st.program_done or st.fault is not None or bool(self.node_fault)
                    or (msg is not None and msg.kind == "stop"))
        tip = self.core.tip_mm if self.core.tip_mm is not None else np.zeros(3)
        beam = self.core.beam_mm if self.core.beam_mm is not None else np.zeros(3)
        burnt = sorted(self.core.burnt_ids) if msg is not None and msg.kind == "treat" else []
        self.node.publish("controller/state", m.ControllerState(
            stamp_ns=max(self.last_stamp, 0), program_id=msg.program_id if msg else -1,
            kind=msg.kind if msg else "none", done=done,
            target_index=-1 if st.target_index is None else int(st.target_index),
            burns_done=st.burns_done, planned=st.burns_planned,
            beam_error_um=-1.0 if st.beam_error_um is None else float(st.beam_error_um),
            d_tip_mm=-1.0 if st.d_tip_mm is None else float(st.d_tip_mm), armed=st.armed,
            beam_mm=np.asarray(beam, float).reshape(3), tip_mm=np.asarray(tip, float),
            axis=getattr(self, "_axis", np.array([0.0, 0.0, -1.0])),
            platform_p_mm=self._pose[0], platform_q_xyzw=self._pose[1],
            program_start_ns=getattr(self, "program_start_ns", -1), goal_mode=st.goal_mode or "",
            fault=st.fault or self.node_fault or "", refusals=dict(st.refusal_counts),
            burnt_ids=[int(i) for i in burnt]))
        self.node.stats.update(ticks=self.ticks, burns=st.burns_done, refusals=dict(st.refusal_counts))


def hosted() -> ControllerNode:
    """The controller as the device's process hosts it (MICRON_CONTROLLER_IN_DEVICE): its own node."""
    return ControllerNode(Node("controller"), load_config(), hosted=True)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="micron service controller")
    p.add_argument("--config", type=Path, default=CONFIG)
    args = p.parse_args(argv)
    node = Node("controller")
    ControllerNode(node, load_config(args.config))
    return serve(node, lambda n: n.run())
