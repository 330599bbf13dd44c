"""Orchestrator node: wires the session core (orchestrator/session.py) to Zenoh. `session/cmd` starts,
pauses, resumes and aborts; `session/state` says where the session is.

The session runs on a thread of its own that takes turns with the node's loop (never both at once):
it runs until it has to wait, then the loop dispatches the next input and hands the turn back, so
the session sees each input in arrival order exactly as a single thread would, and no message
handler ever runs a session or re-enters the dispatcher.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Callable

import yaml

import zenoh

import protocol
from orchestrator.errors import OrchestratorError
from orchestrator.session import Aborted, Session, SessionError
from protocol import messages as m
from services.node import Node, serve

log = logging.getLogger("micron.orchestrator")
CONFIGS = Path(__file__).resolve().parent.parent / "configs"
WAIT_POLL_S = 0.05      # how often a waiting session looks again when no input comes
STATE_EVERY_S = 0.5     # session/state at least this often


def load_session_config(path: Path | None = None) -> dict:
    """configs/session.yaml, or the file MICRON_SESSION_CONFIG names (merged over it)."""
    cfg = yaml.safe_load((CONFIGS / "session.yaml").read_text())
    override = path or os.environ.get("MICRON_SESSION_CONFIG")
    if override:
        for k, v in (yaml.safe_load(Path(override).read_text()) or {}).items():
            cfg[k] = {**cfg[k], **v} if isinstance(v, dict) and isinstance(cfg.get(k), dict) else v
    return cfg


class Turns:
    """A session thread and the node's loop taking turns: `give()` (node side) lets the session run
    until its next `wait_turn()` (session side) or its end."""

    def __init__(self):
        self.cond = threading.Condition()
        self.session_turn = False
        self.thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        return self.thread is not None

    def start(self, body: Callable[[], None]) -> None:
        def run() -> None:
            try:
                body()
            except Exception:  # a bug in the session: logged, and the node serves on
                log.exception("orchestrator: the session failed")
            finally:
                with self.cond:
                    self.thread = None
                    self.session_turn = False
                    self.cond.notify_all()

        with self.cond:
            self.thread = threading.Thread(target=run, name="session", daemon=True)
            self.session_turn = True
            self.thread.start()
            while self.session_turn:
                self.cond.wait()

    def give(self) -> None:
        with self.cond:
            if self.thread is None:
                return
            self.session_turn = True
            self.cond.notify_all()
            while self.session_turn:
                self.cond.wait()

    def wait_turn(self) -> None:
        with self.cond:
            self.session_turn = False
            self.cond.notify_all()
            while not self.session_turn:
                self.cond.wait()


class _Token:
    """A liveliness change, queued to the loop's thread like a message."""
    __slots__ = ("service", "present")

    def __init__(self, service: str, present: bool):
        self.service, self.present = service, present


class Orchestrator:
    """The SessionIO of a Zenoh node, and the handlers that feed the session."""

    def __init__(self, node: Node, config: dict):
        self.node = node
        self.session = Session(self, config)
        self.turns = Turns()
        self.heartbeats: dict[str, float] = {}
        self.last_state_wall = 0.0
        s = self.session
        node.subscribe("session/cmd", self.on_command)
        node.subscribe("device/status", s.on_device)
        node.subscribe("controller/state", s.on_controller)
        # the session keeps only the newest pose: in real time one a newer pose overtook is not handled
        node.subscribe("device/asap/pose", self.on_pose, droppable=lambda p: None if p.lockstep else p.stamp_ns)
        node.subscribe("device/laser/event", s.on_laser)
        node.subscribe("scoring/result", s.on_score)
        node.subscribe("vision/result", s.on_vision)
        node.subscribe("*/heartbeat", self.on_heartbeat)
        node.subscribe("recorder/status", lambda st: s.sup.recorder_status(st.stats))
        prefix = node.key("alive/")
        node.watch_liveliness("alive/*", lambda x: self.on_token(str(x.key_expr)[len(prefix):],
                                                                 x.kind == zenoh.SampleKind.PUT))

    def on_heartbeat(self, hb: m.Heartbeat) -> None:
        now = time.monotonic()
        self.heartbeats[hb.service] = now
        self.session.sup.heartbeat(hb.service, now)

    def on_token(self, service: str, present: bool) -> None:
        """On Zenoh's thread: the permit goes at once if a watched service died; the supervisor learns it
        on the loop's thread, in turn with the session."""
        if not present:
            self.session.lost(service)
        self.node.inbox.put((service, _Token(service, present), self._token))

    def _token(self, tok: "_Token") -> None:
        self.session.sup.token(tok.service, tok.present)
        if not tok.present:
            log.info("orchestrator: %s withdrew its liveliness", tok.service)

    def on_pose(self, pose: m.AsapPose) -> None:
        self.session.on_pose(pose)
        # poses flow at 1 kHz, so the idle callback may never run: the state goes out from here too
        if time.monotonic() - self.last_state_wall > STATE_EVERY_S:
            self.publish_state()

    def on_command(self, cmd: m.SessionCommand) -> None:
        try:
            if cmd.command == "start":
                if self.turns.active or self.session.running:
                    raise OrchestratorError(f"a session is already running (phase {self.session.phases.phase})")
                self.turns.start(lambda: self.run(cmd))   # returns at the session's first wait
                return
            elif self.turns.active:
                self.session.command(cmd)
            elif cmd.command == "abort":
                self.session.disable_laser("abort command")
            else:
                self.session.command(cmd)   # refused by the phase machine, with the reason
        except OrchestratorError as exc:
            self.session.detail = f"{cmd.command} refused: {exc}"
            log.warning("orchestrator: %s", self.session.detail)
        self.publish_state()

    def run(self, cmd: m.SessionCommand) -> None:
        self.session.run(cmd)
        self.publish_state()

    # ------------------------------------------------------------ SessionIO
    def publish(self, rel: str, msg: protocol.Message) -> None:
        self.node.publish(rel, msg)

    def ask_vision(self, req: m.VisionRequest) -> m.VisionReply:
        for reply in self.node.query("vision/rpc", req.encode(), timeout_s=300.0):
            if reply.ok is None:
                raise SessionError(f"vision/rpc {req.action}: {reply.err.payload.to_bytes().decode(errors='replace')}")
            msg = protocol.decode(reply.ok.payload.to_bytes(), m.VisionReply, self.node.key("vision/rpc"))
            if not msg.ok:
                raise SessionError(f"vision: {msg.error}")
            return msg
        raise SessionError(f"vision/rpc {req.action}: no vision service answered")

    def wait(self, until: Callable[[], bool], what: str, timeout_s: float) -> None:
        """On the session's thread: give the turn to the node's loop until `until()` holds."""
        deadline = time.monotonic() + timeout_s
        while not until():
            if self.node.stop_event.is_set():
                raise Aborted(f"aborted while waiting for {what}")
            if time.monotonic() > deadline:
                raise SessionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.turns.wait_turn()

    def alive(self, service: str) -> bool:
        return time.monotonic() - self.heartbeats.get(service, -1e9) < 3.0

    def state_changed(self) -> None:
        self.publish_state()

    # ------------------------------------------------------------ the loop
    def serve(self) -> None:
        node = self.node
        node.install_signal_handlers()
        node.start()
        while not node.stop_event.is_set():
            item = node.next_event(WAIT_POLL_S if self.turns.active else 0.2)
            if item is not None:
                node.dispatch(item)
            if self.turns.active:
                if time.monotonic() - self.last_state_wall > STATE_EVERY_S:
                    self.publish_state()
                self.turns.give()
            elif item is None:
                self.publish_state()
        while self.turns.active:       # a stop: the session aborts on its next look, disarming first
            self.turns.give()

    def publish_state(self) -> None:
        self.last_state_wall = time.monotonic()
        s = self.session
        cmd, c = s.cmd, s.ctrl
        mean = -1.0
        if s.score is not None and s.score.summary.get("mean_um") is not None:
            mean = float(s.score.summary["mean_um"])
        if c is not None and c.kind == "treat":
            s.treat_counts = (c.planned, c.burns_done)
        self.node.publish("session/state", m.SessionState(
            stamp_ns=s.pose.stamp_ns if s.pose else 0, phase=str(s.phases.phase.value),
            scenario=cmd.scenario if cmd else "", seed=cmd.seed if cmd else 0,
            threshold_um=cmd.threshold_um if cmd else 0.0,
            planned=s.treat_counts[0], burnt=s.treat_counts[1],
            running_mean_um=mean, out_dir=cmd.out_dir if cmd else "", detail=s.detail))
        if cmd is not None:
            self.node.publish("session/progress", s.progress.snapshot(
                s.pose.stamp_ns if s.pose else 0, cmd.out_dir, str(s.phases.phase.value), c, mean))


def main(argv: list[str]) -> int:
    node = Node("orchestrator")
    orch = Orchestrator(node, load_session_config())
    return serve(node, lambda n: orch.serve())
