"""The session as a core: calibrate → reconstruct → plan → treat → report, driven by the phase
machine's actions through a small I/O interface, with no Zenoh in sight.

`SessionIO` is everything a session does to the world: publish a message (a controller program, the
plan, the laser's permission, a simulator reset), ask vision, wait until an input satisfies a
condition, and ask whether a service is alive. The node (orchestrator/node.py) fills it with Zenoh
and feeds the inputs (`on_*`); tests fill it with a script.

Every transition's actions are carried out by `act`: a pause withdraws the laser's permission and
holds the controller's program where it is (`hold_motion`), a resume continues it (`resume_motion`)
and, in treatment, permits the laser again. Waits are by device stamps, so the same sequence runs in
real time and in lockstep.
"""
from __future__ import annotations

import json
import logging
import shutil
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

import protocol
from orchestrator import motion, patterns, phases
from orchestrator import report as rep
from orchestrator.errors import OrchestratorError, ResultError
from orchestrator.phases import PhaseMachine
from orchestrator.session_progress import ProgressTracker
from orchestrator.supervision import Supervisor
from protocol import messages as m
from protocol.rig import NOMINAL_TIP_OFFSET_MM

PERMIT_RENEW_S = 0.1   # the device's permit lease is 500 ms
# The probe rests this long after a scan or sweep: vision answers once it has the first frame after the
# window and its exposure's poses; in lockstep nothing ticks without a program (it waited 5 s for them)
REST_S = 0.1

log = logging.getLogger("micron.orchestrator")


class Aborted(Exception):
    pass


class SessionError(OrchestratorError):
    pass


class _Finished(Exception):
    """A session asked to stop after a phase (`until`) has reached it."""


class SessionIO(Protocol):
    def publish(self, rel: str, msg: protocol.Message) -> None:
        """Put `msg` on the key `rel` (below the namespace)."""

    def ask_vision(self, request: m.VisionRequest) -> m.VisionReply:
        """Vision's reply to a request; raises SessionError when it fails or nobody answers."""

    def wait(self, until: Callable[[], bool], what: str, timeout_s: float) -> None:
        """Feed inputs to the session until `until()` holds; raise Aborted on an abort or a stop,
        SessionError on the timeout (wall seconds)."""

    def alive(self, service: str) -> bool:
        """Whether `service` has beaten its heart within the last few seconds."""

    def state_changed(self) -> None:
        """The phase moved on: tell the monitors (session/state)."""


class Session:
    """One orchestrator's sessions, one after the other. Inputs arrive through `on_*`; `run` carries
    one session out; `command` takes the operator's pause, resume and abort while it runs."""

    def __init__(self, io: SessionIO, config: dict):
        self.io, self.cfg = io, config
        self.phases = PhaseMachine()
        self.cmd: m.SessionCommand | None = None
        self.device: m.DeviceStatus | None = None
        self.ctrl: m.ControllerState | None = None
        self.pose: m.AsapPose | None = None
        self.first_pose: m.AsapPose | None = None   # the first pose of this run (after the reset)
        self.score: m.Score | None = None
        self.laser: list[m.LaserEvent] = []
        self.program_id = 0
        self.plan_id = 0
        self.detail = ""
        self.treat_counts = (0, 0)   # (planned, burnt) of this session's treatment, kept after it ends
        self.abort_requested = False
        self.offset_mm = np.array(NOMINAL_TIP_OFFSET_MM)
        self.progress = ProgressTracker()
        self.grant: int | None = None          # the permit this session holds (None: denied)
        self.grant_wall = 0.0
        self.grant_stamp = 0
        self.sup = Supervisor()

    # ------------------------------------------------------------ inputs
    def on_device(self, st: m.DeviceStatus) -> None:
        self.device = st

    def on_controller(self, st: m.ControllerState) -> None:
        self.ctrl = st

    def on_pose(self, pose: m.AsapPose) -> None:
        self.pose = pose
        self.renew_permit()

    def on_laser(self, ev: m.LaserEvent) -> None:
        self.laser.append(ev)

    def on_score(self, score: m.Score) -> None:
        self.score = score

    def on_vision(self, res: m.VisionResult) -> None:
        self.progress.on_vision(res)

    @property
    def running(self) -> bool:
        return self.cmd is not None and self.phases.phase not in ("idle", "done", "aborted")

    # ------------------------------------------------------------ operator commands (while running)
    def command(self, cmd: m.SessionCommand) -> None:
        """Pause, resume or abort; raises OrchestratorError (CommandRefused) when the phase refuses."""
        if cmd.command == "abort":
            self.abort_requested = True
            self.disable_laser("abort command")
        elif cmd.command in ("pause", "resume"):
            self.act(self.phases.handle(cmd.command).actions)
        else:
            raise OrchestratorError(f"a session is already running (phase {self.phases.phase})")

    def act(self, actions) -> None:
        """Carry out a transition's actions that concern the world now; the work actions (run the
        calibration, plan, write the report) are the sequence in `run` itself."""
        for action in actions:
            if action == phases.DISABLE_LASER:
                self.disable_laser(self.phases.phase.value)
            elif action == phases.HOLD_MOTION:
                self.send_program("pause")
            elif action == phases.RESUME_MOTION:
                self.send_program("resume")
            elif action == phases.ARM_LASER and self.phases.phase == "treat":
                self.permit_laser("resume")

    def permit_laser(self, why: str) -> None:
        """A new grant of the session's permit (with the operator's enable): the device arms only with it
        and the controller's request, and only while it is renewed (renew_permit)."""
        self.grant = time.time_ns() & ((1 << 62) - 1)   # never one a device saw before, even after a restart
        self._send_permit(True, why)

    def renew_permit(self) -> None:
        """Every 100 ms of wall or of device time, whichever comes first: the device's lease is 500 ms."""
        if self.grant is None:
            return
        stamp = self.pose.stamp_ns if self.pose else 0
        if time.monotonic() - self.grant_wall >= PERMIT_RENEW_S or stamp - self.grant_stamp >= PERMIT_RENEW_S * 1e9:
            self._send_permit(True, "renew")

    def disable_laser(self, why: str) -> None:
        """Withdraw the permit: the device disarms at once and the grant is dead for good."""
        if self.grant is None:
            self.grant = 0
        self._send_permit(False, why)
        self.grant = None

    def _send_permit(self, permitted: bool, why: str) -> None:
        self.grant_wall, self.grant_stamp = time.monotonic(), self.pose.stamp_ns if self.pose else 0
        self.io.publish("device/cmd/permit", m.SessionPermit(
            stamp_ns=self.grant_stamp, grant_id=self.grant, permitted=permitted,
            operator_enable=permitted, reason=why[:200]))

    def lost(self, service: str) -> None:
        """On Zenoh's thread: a watched service's token is gone. The permit goes at once (the session's
        thread may be seconds behind under load); the abort follows at its next look (supervise)."""
        if service in self.sup.watched and self.grant is not None:
            self.io.publish("device/cmd/permit", m.SessionPermit(
                stamp_ns=self.grant_stamp, grant_id=self.grant, permitted=False, operator_enable=False,
                reason=f"supervision: {service} gone"))

    def supervise(self) -> None:
        """Abort the session (laser first) when a service it rests on is gone or the recorder fails."""
        problem = self.sup.problem(time.monotonic())
        if problem:
            raise SessionError(f"supervision: {problem}")

    def wait(self, until, what: str, timeout_s: float = 600.0) -> None:
        """Until `until()` holds; an abort or a supervision problem ends the wait."""
        self.io.wait(lambda: self.abort_requested or until() or self.sup.problem(time.monotonic()) is not None,
                     what, timeout_s)
        self.renew_permit()
        if self.abort_requested and not until():
            raise Aborted(f"aborted while waiting for {what}")
        self.supervise()

    # ------------------------------------------------------------ the session
    def run(self, cmd: m.SessionCommand) -> str:
        """One whole session; returns "done" or "aborted". Writes session.json and result.json."""
        self.cmd, self.score, self.abort_requested, self.detail = cmd, None, False, ""
        self.treat_counts = (0, 0)
        self.progress.begin("resetting the rig")
        self.laser.clear()
        self.phases = PhaseMachine()
        out = Path(cmd.out_dir)
        report: dict = {"scenario": cmd.scenario, "fidelity": cmd.fidelity, "algorithm": cmd.algorithm, "seed": cmd.seed,
                        "threshold_um": cmd.threshold_um,
                        "rate_hz": cmd.rate_hz, "versions": rep.default_versions()}
        plan = None
        how = self.cfg["scenarios"].get(cmd.scenario, {"tracking": False})
        try:
            out.mkdir(parents=True, exist_ok=True)
            for stale in ("result.json", "session.json", "score.json"):
                (out / stale).unlink(missing_ok=True)
            self.transition("start")
            missing = self.sup.start(bool(how.get("tracking")), time.monotonic(), self.io.alive, out_dir=str(out))
            if missing:
                raise SessionError(f"supervision: not running: {', '.join(missing)}")
            self.reset_world(cmd)
            report["calibration"] = self.calibrate(out)
            report["plane"] = self.reconstruct()
            if cmd.until == "reconstruct":
                self.send_program("stop")
                raise _Finished()
            self.transition("complete")
            plan = self.make_plan(cmd)
            report["plan"] = {"plan_id": plan.plan_id, "targets": len(plan.targets)}
            self.transition("complete")
            report["treat"] = self.treat(cmd, plan)
            self.transition("complete")
            self.finish(report, plan, out)
            self.transition("complete")
            code = "done"
        except _Finished:
            self.disable_laser("calibration run finished")
            while self.phases.phase not in ("done", "aborted"):
                self.phases.handle("complete")  # the phases asked for are done; the rest are skipped
            code = "done"
        except Exception as exc:   # whatever failed (a bug included), the session ends disarmed and aborted
            self.disable_laser(str(exc))
            if not isinstance(exc, (Aborted, SessionError, OrchestratorError, protocol.DecodeError)):
                log.exception("orchestrator: the session failed")
                exc = SessionError(f"{type(exc).__name__}: {exc}")
            try:
                self.send_program("stop")
            except Exception:
                log.exception("orchestrator: the stop program was not sent")
            self.detail = str(exc)
            log.warning("orchestrator: session aborted: %s", exc)
            if self.phases.can("abort"):
                self.phases.handle("abort", str(exc))
            report["aborted"] = str(exc)
            code = "aborted"
        if self.grant is not None:
            self.disable_laser(f"session {code}")
        self.sup.stop()
        report["status"] = code
        report.setdefault("summary", {})
        report.setdefault("device_refusals", self.device_refusals())
        try:
            (out / "session.json").write_text(json.dumps(report, indent=2, default=float))
            if code == "aborted" and not (out / "result.json").exists():
                (out / "result.json").write_text(json.dumps(report, indent=2, default=float))
        except OSError as exc:   # the phase still ends; the reason goes out on session/state
            log.error("orchestrator: cannot write the session's files in %s: %s", out, exc)
            self.detail = f"{self.detail}; result not written: {exc}" if self.detail else f"result not written: {exc}"
            if self.phases.can("abort"):
                self.phases.handle("abort", str(exc))
            code = "aborted"
        return code

    def transition(self, event: str) -> None:
        """Move the phase machine on; a pause holds the session here until resumed."""
        self.phases.handle(event)
        while self.phases.phase == "paused":
            self.wait(lambda: self.phases.phase != "paused", "resume")
        self.io.state_changed()

    def reset_world(self, cmd: m.SessionCommand) -> None:
        self.wait(lambda: self.device is not None, "the device's status", 30)
        if self.device.driver == "sim":
            clock = self.device.clock if self.device.clock in ("realtime", "accelerated") else "accelerated"
            self.device = None
            reset_id = time.time_ns() & ((1 << 62) - 1)   # fresh for every reset, whoever started the session
            self.io.publish("sim/cmd/reset", m.SimReset(scenario=cmd.scenario, seed=cmd.seed, clock=clock,
                                                        request_id=reset_id, fidelity=cmd.fidelity))
            self.wait(lambda: self.device is not None and self.device.reset_id == reset_id
                      and self.device.state == "active", "the simulator reset", 60)
            self.ctrl = None
            # keys travel apart: the new run's first pose may come before or after the status
            self.wait(lambda: self.pose is not None and self.pose.run_id == reset_id,
                      "a first ASAP pose after the reset", 30)
        self.wait(lambda: self.pose is not None, "a first ASAP pose", 30)
        self.first_pose = self.pose

    def neutral(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip, probe axis and RCM from the pose of a definite stamp (the first after the reset, then
        the one each program ended on, as the controller reports it) and the current offset estimate.
        Not "the latest pose heard": in lockstep which one that is depends on process timing."""
        if self.ctrl is not None and self.ctrl.done:
            p, q = self.ctrl.platform_p_mm, self.ctrl.platform_q_xyzw
        else:
            p, q = self.first_pose.platform_p_mm, self.first_pose.platform_q_xyzw
        R = Rotation.from_quat(q).as_matrix()
        offset = self.offset_mm
        tip = p + R @ offset
        axis = R @ offset / np.linalg.norm(offset)
        rcm = tip - self.cfg["rcm_above_tip_mm"] * axis
        return tip, axis, rcm

    def send_program(self, kind: str, **fields) -> int:
        self.program_id += 1
        base = dict(program_id=self.program_id, kind=kind, waypoints=[], targets_mm=np.zeros((0, 3)),
                    target_ids=np.zeros(0, np.int64), threshold_um=0.0, d_lim_mm=float(self.cfg["d_lim_mm"]),
                    rcm_mm=np.zeros(3), mode="automated", rate_hz=0.0, zones=[], tracking=False,
                    calibration_id=-1, surface_id=-1, operator_enable=False,
                    run_id=self.first_pose.run_id if self.first_pose is not None else -1)
        base.update(fields)
        self.io.publish("controller/cmd", m.ControllerProgram(**base))
        return self.program_id

    def run_trajectory(self, prog: motion.MotionProgram, **fields) -> tuple[int, int]:
        """Run `prog`, then rest REST_S where it ended; (start, end) of `prog` itself, device ns."""
        wps = [m.Waypoint(t_s=float(t), tip_mm=np.asarray(tip, float), rcm_mm=np.asarray(rcm, float))
               for t, tip, rcm in [*prog.waypoints, prog.waypoints[-1]._replace(t_s=prog.duration_s + REST_S)]]
        pid = self.send_program("trajectory", waypoints=wps, **fields)
        self.wait(lambda: self.ctrl is not None and self.ctrl.program_id == pid and self.ctrl.done,
                  f"the {prog.name} to finish")
        if self.ctrl.fault:
            raise SessionError(f"{prog.name}: controller fault {self.ctrl.fault}")
        start = self.ctrl.program_start_ns
        return start, start + int(round(prog.duration_s * 1e9))

    def vision(self, action: str, start_ns: int = 0, end_ns: int = 0, path: str = "") -> m.VisionReply:
        return self.io.ask_vision(m.VisionRequest(action=action, start_ns=start_ns, end_ns=end_ns, path=path,
                                                  algorithm=self.cmd.algorithm if self.cmd else "micron"))

    def calibrate(self, out: Path) -> dict:
        if self.cmd is not None and self.cmd.calibration:
            return self.load_calibration(self.cmd.calibration, out)
        self.offset_mm = np.array(NOMINAL_TIP_OFFSET_MM)
        tip, axis, rcm = self.neutral()
        surface_point = tip + self.cfg["d_lim_mm"] * axis
        prog = motion.calibration_scan(tip, rcm, surface_point_mm=surface_point, **self.cfg["calibration_scan"])
        self.progress.begin("calibration scan", "tip samples", "tip", prog.duration_s, self.program_id + 1)
        start, end = self.run_trajectory(prog)
        self.progress_step("solving the calibration", note=self.progress_count())
        reply = self.vision("calibrate", start, end, str(out / "calibration.json"))
        self.calibration = reply.calibration
        self.offset_mm = np.asarray(reply.calibration.tip_offset_mm, float)
        self.transition("complete")
        return reply.report

    def load_calibration(self, path: str, out: Path) -> dict:
        """A saved calibration instead of the scan (cameras and tool unchanged); the run folder keeps a copy."""
        self.progress_step("loading the calibration")
        reply = self.vision("load_calibration", path=path)
        self.calibration = reply.calibration
        self.offset_mm = np.asarray(reply.calibration.tip_offset_mm, float)
        report = dict(reply.report)
        if Path(path).resolve() != (out / "calibration.json").resolve():
            try:
                shutil.copyfile(path, out / "calibration.json")
            except OSError as exc:   # vision's file system, not necessarily this process's
                report["copy"] = f"not copied into the run folder: {exc}"
        self.transition("complete")
        return report

    def reconstruct(self) -> dict:
        tip, axis, rcm = self.neutral()
        prog = motion.reconstruction_sweep(tip, rcm, surface_point_mm=tip + self.cfg["d_lim_mm"] * axis,
                                           height_mm=self.cfg["d_lim_mm"], **self.cfg["reconstruction_sweep"])
        self.progress.begin("reconstruction sweep", "beam spots", "beam", prog.duration_s, self.program_id + 1)
        start, end = self.run_trajectory(prog, calibration_id=self.calibration.calibration_id)
        self.progress_step("fitting the plane", note=self.progress_count())
        reply = self.vision("reconstruct", start, end)
        if reply.calibration is not None:      # the matrices were refined with the beam's spots
            self.calibration = reply.calibration
        self.surface = reply.surface
        s = reply.surface
        tip, axis, _ = self.neutral()
        t = float(np.dot(s.point_mm - tip, s.normal) / np.dot(axis, s.normal))
        return {**reply.report, "surface_id": s.surface_id, "normal": s.normal.tolist(), "point_mm": s.point_mm.tolist(),
                "axis_u": s.axis_u.tolist(), "axis_v": s.axis_v.tolist(), "H": s.H.tolist(),
                "pattern_centre_mm": (tip + t * axis).tolist()}

    def make_plan(self, cmd: m.SessionCommand) -> m.Plan:
        self.progress_step("planning the pattern")
        pattern = patterns.load_targets(cmd.pattern) if cmd.pattern else patterns.paper_pattern()
        zones = [patterns.AvoidanceZone(np.asarray(z["center_uv_mm"], float), float(z["radius_mm"]), z.get("name", "zone"))
                 for z in self.cfg.get("zones", [])]
        pattern = patterns.plan(pattern, zones)
        s = self.surface
        tip, axis, rcm = self.neutral()
        # the pattern is centred where the probe's axis meets the plane now
        t = float(np.dot(s.point_mm - tip, s.normal) / np.dot(axis, s.normal))
        centre = tip + t * axis
        frame = patterns.plane_frame(centre, s.normal, s.axis_u)
        pts = frame.to_mm(pattern.targets_uv_mm)
        self.plan_id += 1
        self.plan_rcm = rcm
        self.plan_zones = [m.Zone(center_mm=frame.to_mm(np.asarray(z.center_uv_mm, float)[None])[0],
                                  radius_mm=z.radius_mm) for z in zones]
        plan = m.Plan(plan_id=self.plan_id, stamp_ns=self.ctrl.stamp_ns,
                      targets=[m.Target(target_id=i, uv_mm=np.asarray(uv, float), p_mm=p)
                               for i, (uv, p) in enumerate(zip(pattern.targets_uv_mm, pts))],
                      zones=self.plan_zones, threshold_um=cmd.threshold_um, surface_id=s.surface_id)
        self.io.publish("session/plan", plan)
        return plan

    def treat(self, cmd: m.SessionCommand, plan: m.Plan) -> dict:
        how = self.cfg["scenarios"].get(cmd.scenario, {"mode": "automated", "tracking": False})
        targets = np.array([t.p_mm for t in plan.targets])
        check = {"margin_um": 100.0, "manual_um": 500.0, **self.cfg.get("device_check", {})}   # session.yaml's
        self.io.publish("device/cmd/plan", m.DevicePlan(
            plan_id=plan.plan_id, tip_offset_mm=np.asarray(self.calibration.tip_offset_mm, float),
            plane_normal=np.asarray(self.surface.normal, float), plane_point_mm=np.asarray(self.surface.point_mm, float),
            target_ids=np.array([t.target_id for t in plan.targets], np.int64), targets_mm=targets,
            zones=self.plan_zones, tracking=bool(how["tracking"]),
            tolerance_um=float(check["manual_um"] if how["mode"] == "manual"
                               else cmd.threshold_um + check["margin_um"])))
        self.permit_laser("treat")
        self.progress.begin("treatment", "targets burnt", total=len(plan.targets))
        pid = self.send_program("treat", targets_mm=targets, target_ids=np.array([t.target_id for t in plan.targets]),
                                threshold_um=float(cmd.threshold_um), rcm_mm=self.plan_rcm, mode=how["mode"],
                                rate_hz=float(cmd.rate_hz or 1.0), zones=self.plan_zones, tracking=bool(how["tracking"]),
                                calibration_id=self.calibration.calibration_id, surface_id=self.surface.surface_id,
                                operator_enable=True, algorithm=cmd.algorithm)
        self.wait(lambda: self.ctrl is not None and self.ctrl.program_id == pid, "the treatment to start", 60)
        start_ns = self.ctrl.program_start_ns
        limit_ns = int(self.cfg["treat_timeout_s"] * 1e9)
        # a pause sends programs of its own (hold, resume): the treatment is the latest *treat* state
        self.wait(lambda: (self._treat_state(pid) and self.ctrl.done)
                  or (self.pose is not None and self.pose.stamp_ns - start_ns > limit_ns), "the treatment", 3600)
        if not (self._treat_state(pid) and self.ctrl.done):
            raise SessionError(f"treatment not finished after {self.cfg['treat_timeout_s']:.0f} device seconds")
        if self.ctrl.fault:
            raise SessionError(f"treatment stopped: controller fault {self.ctrl.fault}")
        # the controller counted its burns from the device's laser events; those travel on their own
        # key and may come after its "done": the time is the last burn's, so wait for all of them
        burns = self.ctrl.burns_done
        try:
            self.wait(lambda: sum(e.fired for e in self.laser) >= burns, "the treatment's laser events", 10)
        except SessionError:   # counted otherwise (a manual trial's burns): the events there are all there is
            log.warning("orchestrator: %d laser events for %d burns", sum(e.fired for e in self.laser), burns)
        self.disable_laser("treatment finished")
        fired = [e for e in self.laser if e.fired]
        end_ns = max((e.stamp_ns for e in fired), default=start_ns)
        self.send_program("stop")
        return {"start_ns": start_ns, "end_ns": end_ns, "time_s": (end_ns - start_ns) / 1e9,
                "burns": len(fired), "refusals": dict(self.ctrl.refusals),
                "device_refusals": self.device_refusals(),
                "device_check_um": [round(e.check_error_um, 1) for e in fired]}

    def device_refusals(self) -> dict:
        """The device's refused shots of this session, counted by reason."""
        return dict(Counter(r for e in self.laser if not e.fired for r in e.refusals))

    def progress_count(self) -> str:
        done, _ = self.progress.counts(self.ctrl)
        return f"{done:.0f} {self.progress.unit}"

    def progress_step(self, activity: str, note: str = "") -> None:
        """A step with nothing to count (a solve, a fit, the plan): shown at once, as it starts."""
        self.progress.begin(activity, note=note)
        self.io.state_changed()

    def _treat_state(self, pid: int) -> bool:
        """The controller reports on the treatment `pid` (a pause's hold and resume act on it)."""
        return self.ctrl is not None and self.ctrl.program_id >= pid and self.ctrl.kind == "treat"

    # ------------------------------------------------------------ report
    def finish(self, report: dict, plan: m.Plan, out: Path) -> None:
        """result.json from the treatment and, when a scoring service runs, its score: errors from
        truth, and from the post-operative image when there is one (the simulator's; a real rig has
        none yet, and the result says so)."""
        score = None
        if self.io.alive("scoring"):
            self.progress_step("scoring the burns", note=f"{report['treat']['burns']} burns")
            postop = self.device is not None and self.device.driver == "sim"
            self.wait(lambda: self.score is not None and self.score.plan_id == plan.plan_id
                      and (bool(self.score.image_summary) or not postop), "the scoring service",
                      self.cfg["scoring_timeout_s"])
            score = self.score
        result = rep.result_from_session(report, plan, score)
        if score is None:
            result["scoring"] = "no scoring service: errors from truth are not available"
        elif not score.image_summary:
            result["image_scoring"] = "no post-operative image (only the simulator provides one)"
        report.update(result)       # session.json carries the same numbers and the run's own fields
        try:
            rep.write_result(out / "result.json", result)
        except ResultError as exc:
            report["invalid"] = result["invalid"] = str(exc)
            log.error("orchestrator: result.json does not validate: %s", exc)
            (out / "result.json").write_text(json.dumps(result, indent=2, default=float))
