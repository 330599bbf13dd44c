"""Orchestrator node: the session's phases, driven by `session/cmd`, published on `session/state`.

A session runs idle → calibrate → reconstruct → plan → treat → report → done (or aborted). Each phase
hands a program to the controller or a request to vision and waits for its answer by device stamps, so
the same sequence runs in real time and in lockstep. An abort at any phase disables the laser first.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

import protocol
from orchestrator import motion, patterns
from orchestrator.errors import OrchestratorError, ResultError
from orchestrator.phases import PhaseMachine
from orchestrator.report import default_versions, validate_result
from orchestrator.session_progress import ProgressTracker
from protocol import messages as m
from services.node import Node, serve

log = logging.getLogger("micron.orchestrator")
CONFIGS = Path(__file__).resolve().parent.parent / "configs"


class Aborted(Exception):
    pass


class SessionError(OrchestratorError):
    pass


class _Finished(Exception):
    """A session asked to stop after a phase (`until`) has reached it."""


def load_session_config(path: Path | None = None) -> dict:
    """configs/session.yaml, or the file MICRON_SESSION_CONFIG names (merged over it)."""
    cfg = yaml.safe_load((CONFIGS / "session.yaml").read_text())
    override = path or os.environ.get("MICRON_SESSION_CONFIG")
    if override:
        for k, v in (yaml.safe_load(Path(override).read_text()) or {}).items():
            cfg[k] = {**cfg[k], **v} if isinstance(v, dict) and isinstance(cfg.get(k), dict) else v
    return cfg


class Orchestrator:
    def __init__(self, node: Node, config: dict):
        self.node, self.cfg = node, config
        self.phases = PhaseMachine()
        self.cmd: m.SessionCommand | None = None
        self.device: m.DeviceStatus | None = None
        self.ctrl: m.ControllerState | None = None
        self.pose: m.AsapPose | None = None
        self.score: m.Score | None = None
        self.laser: list[m.LaserEvent] = []
        self.program_id = 0
        self.plan_id = 0
        self.detail = ""
        self.treat_counts = (0, 0)   # (planned, burnt) of this session's treatment, kept after it ends
        self.abort_requested = False
        self.last_state_wall = 0.0
        node.subscribe("session/cmd", self.on_command)
        node.subscribe("device/status", lambda s: setattr(self, "device", s))
        node.subscribe("controller/state", lambda s: setattr(self, "ctrl", s))
        node.subscribe("device/asap/pose", self.on_pose)
        node.subscribe("device/laser/event", self.laser.append)
        node.subscribe("scoring/result", lambda s: setattr(self, "score", s))
        self.progress = ProgressTracker()
        node.subscribe("vision/result", self.progress.on_vision)
        self.heartbeats: dict[str, float] = {}
        node.subscribe("*/heartbeat", lambda hb: self.heartbeats.__setitem__(hb.service, time.monotonic()))

    def on_pose(self, pose: m.AsapPose) -> None:
        self.pose = pose
        # poses flow at 1 kHz, so the idle callback may never run: the state goes out from here too
        if time.monotonic() - self.last_state_wall > 0.5:
            self.publish_state()

    # ------------------------------------------------------------ commands
    def on_command(self, cmd: m.SessionCommand) -> None:
        try:
            if cmd.command == "start":
                if self.cmd is not None and self.phases.phase not in ("idle", "done", "aborted"):
                    raise OrchestratorError(f"a session is already running (phase {self.phases.phase})")
                # the session runs inside this handler; its waits keep serving messages (abort among them)
                self.run_session(cmd)
            elif cmd.command == "abort":
                self.abort_requested = True
                self.disable_laser("abort command")
            elif cmd.command == "pause":
                # the laser goes first; the controller's interlock also refuses while not treating
                self.act(self.phases.handle("pause").actions)
            elif cmd.command == "resume":
                self.act(self.phases.handle("resume").actions)
        except OrchestratorError as exc:
            self.detail = f"{cmd.command} refused: {exc}"
            log.warning("orchestrator: %s", self.detail)
        self.publish_state()

    def act(self, actions) -> None:
        for action in actions:
            if action == "disable_laser":
                self.disable_laser("pause")
            elif action == "arm_laser" and self.phases.phase == "treat":
                self.permit_laser("resume")

    def permit_laser(self, why: str) -> None:
        """The session's permission to arm: the device arms only with it and the controller's request."""
        self.node.publish("device/cmd/enable", m.DeviceEnable(stamp_ns=self.pose.stamp_ns if self.pose else 0,
                                                             enabled=True, laser_armed=True,
                                                             source=f"orchestrator: {why}"))

    def disable_laser(self, why: str) -> None:
        stamp = self.pose.stamp_ns if self.pose else 0
        self.node.publish("device/cmd/enable", m.DeviceEnable(stamp_ns=stamp, enabled=False, laser_armed=False,
                                                             source=f"orchestrator: {why}"))

    # ------------------------------------------------------------ waiting
    def wait(self, until, what: str, timeout_s: float = 600.0) -> None:
        """Serve messages until `until()` holds; an abort or a stop ends the wait."""
        deadline = time.monotonic() + timeout_s
        while not until():
            if self.abort_requested or self.node.stop_event.is_set():
                raise Aborted(f"aborted while waiting for {what}")
            if time.monotonic() > deadline:
                raise SessionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            item = self.node.next_event(0.05)
            if item is not None:
                self.node.dispatch(item)
            if time.monotonic() - self.last_state_wall > 0.5:
                self.publish_state()

    def idle(self) -> None:
        self.publish_state()

    # ------------------------------------------------------------ the session
    def run_session(self, cmd: m.SessionCommand) -> None:
        self.cmd, self.score, self.abort_requested, self.detail = cmd, None, False, ""
        self.treat_counts = (0, 0)
        self.progress.begin("resetting the rig")
        self.laser.clear()
        self.phases = PhaseMachine()
        out = Path(cmd.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for stale in ("result.json", "session.json", "score.json"):
            (out / stale).unlink(missing_ok=True)
        report: dict = {"scenario": cmd.scenario, "fidelity": cmd.fidelity, "seed": cmd.seed, "threshold_um": cmd.threshold_um,
                        "rate_hz": cmd.rate_hz, "versions": default_versions()}
        try:
            self.transition("start")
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
        except (Aborted, SessionError, OrchestratorError, protocol.DecodeError) as exc:
            self.disable_laser(str(exc))
            self.send_program("stop")
            self.detail = str(exc)
            log.warning("orchestrator: session aborted: %s", exc)
            if self.phases.can("abort"):
                self.phases.handle("abort", str(exc))
            report["aborted"] = str(exc)
            code = "aborted"
        report["status"] = code
        report.setdefault("summary", {})
        (out / "session.json").write_text(json.dumps(report, indent=2, default=float))
        if code == "aborted" and not (out / "result.json").exists():
            (out / "result.json").write_text(json.dumps(report, indent=2, default=float))
        self.publish_state()

    def transition(self, event: str) -> None:
        """Move the phase machine on; a pause holds the session here until resumed."""
        self.phases.handle(event)
        while self.phases.phase == "paused":
            self.wait(lambda: self.phases.phase != "paused", "resume")
        self.publish_state()

    def reset_world(self, cmd: m.SessionCommand) -> None:
        self.wait(lambda: self.device is not None, "the device's status", 30)
        if self.device.driver == "sim":
            clock = self.device.clock if self.device.clock in ("realtime", "accelerated") else "accelerated"
            self.device = None
            reset_id = time.time_ns() & ((1 << 62) - 1)   # fresh for every reset, whoever started the session
            self.node.publish("sim/cmd/reset", m.SimReset(scenario=cmd.scenario, seed=cmd.seed, clock=clock,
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

    offset_mm = np.array([0.0, 0.0, 54.0])

    def send_program(self, kind: str, **fields) -> int:
        self.program_id += 1
        base = dict(program_id=self.program_id, kind=kind, waypoints=[], targets_mm=np.zeros((0, 3)),
                    target_ids=np.zeros(0, np.int64), threshold_um=0.0, d_lim_mm=float(self.cfg["d_lim_mm"]),
                    rcm_mm=np.zeros(3), mode="automated", rate_hz=0.0, zones=[], tracking=False,
                    calibration_id=-1, surface_id=-1, operator_enable=False)
        base.update(fields)
        self.node.publish("controller/cmd", m.ControllerProgram(**base))
        return self.program_id

    def run_trajectory(self, prog: motion.MotionProgram, **fields) -> tuple[int, int]:
        wps = [m.Waypoint(t_s=float(w.t_s), tip_mm=np.asarray(w.tip_mm, float), rcm_mm=np.asarray(w.rcm_mm, float))
               for w in prog.waypoints]
        pid = self.send_program("trajectory", waypoints=wps, **fields)
        self.wait(lambda: self.ctrl is not None and self.ctrl.program_id == pid and self.ctrl.done,
                  f"the {prog.name} to finish")
        if self.ctrl.fault:
            raise SessionError(f"{prog.name}: controller fault {self.ctrl.fault}")
        return self.ctrl.program_start_ns, self.ctrl.stamp_ns

    def vision(self, action: str, start_ns: int = 0, end_ns: int = 0, path: str = "") -> m.VisionReply:
        req = m.VisionRequest(action=action, start_ns=start_ns, end_ns=end_ns, path=path)
        replies = self.node.session.get(self.node.key("vision/rpc"), payload=req.encode(), timeout=300.0)
        for reply in replies:
            if reply.ok is None:
                raise SessionError(f"vision/rpc {action}: {reply.err.payload.to_bytes().decode(errors='replace')}")
            msg = protocol.decode(reply.ok.payload.to_bytes(), m.VisionReply, self.node.key("vision/rpc"))
            if not msg.ok:
                raise SessionError(f"vision: {msg.error}")
            return msg
        raise SessionError(f"vision/rpc {action}: no vision service answered")

    def calibrate(self, out: Path) -> dict:
        self.offset_mm = np.array([0.0, 0.0, 54.0])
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
        self.node.publish("session/plan", plan)
        return plan

    def treat(self, cmd: m.SessionCommand, plan: m.Plan) -> dict:
        how = self.cfg["scenarios"].get(cmd.scenario, {"mode": "automated", "tracking": False})
        targets = np.array([t.p_mm for t in plan.targets])
        self.permit_laser("treat")
        self.progress.begin("treatment", "targets burnt", total=len(plan.targets))
        pid = self.send_program("treat", targets_mm=targets, target_ids=np.array([t.target_id for t in plan.targets]),
                                threshold_um=float(cmd.threshold_um), rcm_mm=self.plan_rcm, mode=how["mode"],
                                rate_hz=float(cmd.rate_hz or 1.0), zones=self.plan_zones, tracking=bool(how["tracking"]),
                                calibration_id=self.calibration.calibration_id, surface_id=self.surface.surface_id,
                                operator_enable=True)
        self.wait(lambda: self.ctrl is not None and self.ctrl.program_id == pid, "the treatment to start", 60)
        start_ns = self.ctrl.program_start_ns
        limit_ns = int(self.cfg["treat_timeout_s"] * 1e9)
        self.wait(lambda: (self.ctrl.program_id == pid and self.ctrl.done)
                  or (self.pose is not None and self.pose.stamp_ns - start_ns > limit_ns), "the treatment", 3600)
        if not (self.ctrl.program_id == pid and self.ctrl.done):
            raise SessionError(f"treatment not finished after {self.cfg['treat_timeout_s']:.0f} device seconds")
        if self.ctrl.fault:
            raise SessionError(f"treatment stopped: controller fault {self.ctrl.fault}")
        fired = [e for e in self.laser if e.fired]
        end_ns = max((e.stamp_ns for e in fired), default=start_ns)
        self.send_program("stop")
        return {"start_ns": start_ns, "end_ns": end_ns, "time_s": (end_ns - start_ns) / 1e9,
                "burns": len(fired), "refusals": dict(self.ctrl.refusals),
                "device_refusals": sum(1 for e in self.laser if not e.fired)}

    def finish(self, report: dict, plan: m.Plan, out: Path) -> None:
        treat = report["treat"]
        summary = {"planned": len(plan.targets), "burnt": treat["burns"], "mean_um": None, "std_um": None,
                   "max_um": None, "time_s": treat["time_s"]}
        report["refusals"] = treat["refusals"]
        report["summary"] = summary
        report["image_summary"] = {}
        report["targets"] = [{"id": t.target_id, "target_mm": t.p_mm.tolist(), "target_uv_mm": t.uv_mm.tolist(),
                              "burn_mm": None, "burn_uv_mm": None, "error_um": None, "image_error_um": None}
                             for t in plan.targets]
        scoring_alive = self._scoring_alive()
        if scoring_alive:
            self.progress_step("scoring the burns", note=f"{treat['burns']} burns")
            self.wait(lambda: self.score is not None and self.score.plan_id == plan.plan_id
                      and bool(self.score.image_summary), "the scoring service", self.cfg["scoring_timeout_s"])
            s = self.score
            summary.update({k: s.summary.get(k) for k in ("burnt", "mean_um", "std_um", "max_um")})
            report["image_summary"] = dict(s.image_summary, time_s=treat["time_s"])
            by_id = {t.target_id: t for t in s.targets}
            for row in report["targets"]:
                ts = by_id.get(row["id"])
                if ts is not None:
                    row.update(burn_mm=ts.burn_mm.tolist() if ts.burnt else None,
                               burn_uv_mm=ts.burn_uv_mm.tolist() if ts.burnt else None,
                               error_um=ts.error_um if ts.burnt else None,
                               image_error_um=ts.image_error_um if ts.image_error_um >= 0 else None)
            report["postop_png"] = s.postop_png
        else:
            report["scoring"] = "no scoring service: errors from truth are not available"
            report["image_summary"] = None
        report["summary"]["burnt"] = sum(t["error_um"] is not None for t in report["targets"]) if scoring_alive \
            else treat["burns"]
        try:
            validate_result(report)
        except ResultError as exc:
            report["invalid"] = str(exc)
            log.error("orchestrator: result.json does not validate: %s", exc)
        (out / "result.json").write_text(json.dumps(report, indent=2, default=float))

    def _scoring_alive(self) -> bool:
        return time.monotonic() - self.heartbeats.get("scoring", -1e9) < 3.0

    # ------------------------------------------------------------ state
    def progress_count(self) -> str:
        done, _ = self.progress.counts(self.ctrl)
        return f"{done:.0f} {self.progress.unit}"

    def progress_step(self, activity: str, note: str = "") -> None:
        """A step with nothing to count (a solve, a fit, the plan): published at once, as it starts."""
        self.progress.begin(activity, note=note)
        self.publish_state()

    def publish_state(self) -> None:
        self.last_state_wall = time.monotonic()
        cmd = self.cmd
        c = self.ctrl
        mean = -1.0
        if self.score is not None and self.score.summary.get("mean_um") is not None:
            mean = float(self.score.summary["mean_um"])
        if c is not None and c.kind == "treat":
            self.treat_counts = (c.planned, c.burns_done)
        self.node.publish("session/state", m.SessionState(
            stamp_ns=self.pose.stamp_ns if self.pose else 0, phase=str(self.phases.phase.value),
            scenario=cmd.scenario if cmd else "", seed=cmd.seed if cmd else 0,
            threshold_um=cmd.threshold_um if cmd else 0.0,
            planned=self.treat_counts[0], burnt=self.treat_counts[1],
            running_mean_um=mean, out_dir=cmd.out_dir if cmd else "", detail=self.detail))
        if cmd is not None:
            self.node.publish("session/progress", self.progress.snapshot(
                self.pose.stamp_ns if self.pose else 0, cmd.out_dir, str(self.phases.phase.value), c, mean))


def main(argv: list[str]) -> int:
    node = Node("orchestrator")
    orch = Orchestrator(node, load_session_config())
    return serve(node, lambda n: n.run(on_idle=orch.idle, idle_s=0.2))
