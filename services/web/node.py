"""Web monitor node: http://127.0.0.1:8080 shows the session live and drives it.

    micron service web [--host 127.0.0.1] [--port 8080] [--fps 15] [--width 400]

The page asks for the token `micron up` prints (http://127.0.0.1:8080/?token=...) and checks Host and
Origin (services/web/guard.py); MICRON_WEB_ALLOWED_HOSTS adds names it answers to beside loopback's.
Environment: MICRON_WEB_HOST, MICRON_WEB_PORT, MICRON_WEB_FPS, MICRON_WEB_WIDTH, MICRON_RUNS_DIR
(where sessions started from the page write, default ./runs). The cameras are subscribed only while
a page is open, decimated to `fps` before they are decoded and downscaled to `width` px before JPEG
encoding, so the service costs little CPU. The HTTP server (uvicorn) runs on its own thread; every
message handler, the JPEG encoding and publishing run on the node's loop, as in every service. A
port in use is retried every few seconds rather than fatal: a monitor must never take the rig's
services down.
"""
from __future__ import annotations

import argparse
import logging
import os
import socket
import threading
import time
from pathlib import Path

import uvicorn
import zenoh

import protocol
from protocol import messages as m
from protocol.codec import DecodeError
from services.scene import images
from services.monitor.model import KEYS, MonitorModel
from services.monitor.rate import RateCap
from services.node import Node, serve
from services import zconfig
from services.security import credentials
from services.web.app import CAMERAS, Hub, create_app, session_command
from services.web.guard import LOOPBACK_NAMES, Guard

log = logging.getLogger("micron.web")
RETRY_S = 5.0


def parse(argv: list[str]) -> argparse.Namespace:
    env = os.environ.get
    p = argparse.ArgumentParser(prog="micron service web", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default=env("MICRON_WEB_HOST", "127.0.0.1"))
    p.add_argument("--port", type=int, default=int(env("MICRON_WEB_PORT", "8080")))
    p.add_argument("--fps", type=float, default=float(env("MICRON_WEB_FPS", "15")),
                   help="at most this many frames a second per camera to the page")
    p.add_argument("--width", type=int, default=int(env("MICRON_WEB_WIDTH", "400")),
                   help="frames are downscaled to this width (px) before JPEG encoding")
    p.add_argument("--quality", type=int, default=70, help="JPEG quality")
    p.add_argument("--runs-dir", default=env("MICRON_RUNS_DIR", "runs"))
    return p.parse_args(argv)


def make_guard(host: str) -> Guard:
    """The token when secured (missing: CredentialError, one line), and the names this page answers to."""
    names = list(LOOPBACK_NAMES)
    if host not in ("0.0.0.0", "::", ""):
        names.append(host.lower())
    names += [h.strip().lower() for h in os.environ.get("MICRON_WEB_ALLOWED_HOSTS", "").split(",") if h.strip()]
    return Guard(credentials.web_token() if zconfig.secured() else None, tuple(dict.fromkeys(names)))


class Event:
    """Something the server's thread hands to the node's loop (not a tuple: those are queries)."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


class HttpServer:
    """uvicorn on a socket bound here, so that a busy port is a retry, not an exit."""

    def __init__(self, app, host: str, port: int):
        self.app, self.host, self.port = app, host, port
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None
        self.error = ""

    def try_start(self) -> bool:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            self.error = f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}"
            return False
        self.port = sock.getsockname()[1]
        # an open page must not hold the service's stop: connections get a second to close
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", lifespan="off",
                                                    ws_ping_interval=None, timeout_graceful_shutdown=1))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, name="web-http",
                                       daemon=True)
        self.thread.start()
        self.error = ""
        return True

    def stop(self) -> None:
        if self.server is not None:
            self.server.should_exit = True
        if self.thread is not None:
            self.thread.join(timeout=5.0)


class WebNode:
    def __init__(self, node: Node, args: argparse.Namespace):
        self.node, self.args = node, args
        self.lock = threading.Lock()      # the model is read by the server's thread
        self.model = MonitorModel()
        for rel in KEYS:
            node.subscribe(rel, self.on_message)
        self.hub = Hub(self.snapshot, self.command, self.clients_changed)
        self.http = HttpServer(create_app(self.hub, make_guard(args.host)), args.host, args.port)
        self.cameras: dict[str, zenoh.Subscriber] = {}
        self.caps = {c: RateCap(args.fps) for c in CAMERAS}
        self.received = {c: 0 for c in CAMERAS}   # camera samples heard, before the rate cap
        self.encoded = {c: 0 for c in CAMERAS}
        self.last_try = -1e9
        self.last_tick = -1e9

    # ------------------------------------------------------------ messages
    def on_message(self, msg: m.Message) -> None:
        with self.lock:
            self.model.on_message(msg)
        if isinstance(msg, m.VisionResult) and self.cameras:
            self.hub.put_vision(msg.seq, msg.beam_left_px.tolist() if msg.beam_valid else None,
                                msg.tip_left_px.tolist() if msg.tip_valid else None)
        self.tick()

    def tick(self) -> None:
        """The loop's on_idle runs only when nothing comes; under traffic this keeps retries going."""
        if time.monotonic() - self.last_tick >= 1.0:
            self.last_tick = time.monotonic()
            self.idle()

    def snapshot(self) -> dict:
        with self.lock:
            snap = self.model.snapshot()
        # what the cameras deliver and what the page is sent: tells a slow source from a slow monitor
        snap["feed"] = {"received": dict(self.received), "encoded": dict(self.encoded), "fps_cap": self.args.fps}
        return snap

    # ------------------------------------------------------------ commands (from the server's thread)
    def command(self, body: dict) -> dict:
        with self.lock:
            out_dir = self.model.session.out_dir if self.model.session is not None else ""
        cmd = session_command(body, Path(self.args.runs_dir), out_dir)
        self.node.inbox.put(("session/cmd", Event(cmd), self.publish_command))
        return {"ok": True, "command": cmd.command, "request_id": cmd.request_id, "out_dir": cmd.out_dir}

    def publish_command(self, event: Event) -> None:
        log.info("web: sending %s (%s)", event.value.command, event.value.out_dir or "-")
        self.node.publish("session/cmd", event.value)

    # ------------------------------------------------------------ cameras, while a page is open
    def clients_changed(self, n: int) -> None:
        self.node.inbox.put(("web/clients", Event(n), self.on_clients))

    def on_clients(self, event: Event) -> None:
        watching = event.value > 0
        for cam in CAMERAS:
            rel = f"device/camera/{cam}"
            if watching and cam not in self.cameras:
                self.cameras[cam] = self.node.subscribe_raw(
                    rel, lambda s, cam=cam: self.on_camera(cam, s), keep=False)
            elif not watching and cam in self.cameras:
                self.cameras.pop(cam).undeclare()
        self.node.stats["clients"] = event.value

    def on_camera(self, cam: str, sample: zenoh.Sample) -> None:
        """On a zenoh thread: drop what the rate cap does not need before decoding it."""
        self.received[cam] += 1
        if not self.caps[cam].due(time.monotonic()):
            return
        key = str(sample.key_expr)
        try:
            frame = protocol.decode(sample.payload.to_bytes(), m.CameraFrame, key)
        except DecodeError as exc:
            self.node.reject(key, exc)
            return
        self.node.inbox.put((key, frame, self.encode))

    def encode(self, frame: m.CameraFrame) -> None:
        try:
            jpeg = images.frame_jpeg(frame, quality=self.args.quality, width_px=self.args.width)
        except ValueError as exc:
            self.node.reject(f"{self.node.ns}/device/camera/{frame.camera}", exc)
            return
        self.hub.put_frame(frame.camera, frame.seq, frame.width_px, frame.height_px, jpeg)
        self.encoded[frame.camera] += 1
        with self.lock:
            self.model.on_message(frame)
        self.tick()

    # ------------------------------------------------------------ lifecycle
    def ensure_http(self) -> None:
        if self.http.thread is not None or time.monotonic() - self.last_try < RETRY_S:
            return
        self.last_try = time.monotonic()
        if self.http.try_start():
            self.node.stats["http"] = f"http://{self.args.host}:{self.http.port}"
            log.info("web: serving http://%s:%d", self.args.host, self.http.port)
        else:
            if self.node.stats.get("http") != f"not serving: {self.http.error}":  # said once, not every retry
                log.error("web: %s; retrying every %.0f s", self.http.error, RETRY_S)
            self.node.stats["http"] = f"not serving: {self.http.error}"

    def idle(self) -> None:
        self.ensure_http()
        self.node.stats.update(frames_received=sum(self.received.values()), frames_encoded=sum(self.encoded.values()),
                               frames_sent=self.hub.sent_frames)

    def close(self) -> None:
        for sub in self.cameras.values():
            sub.undeclare()
        self.cameras.clear()
        self.http.stop()


def main(argv: list[str]) -> int:
    args = parse(argv)
    node = Node("web")
    web = WebNode(node, args)

    def body(n: Node) -> None:
        try:
            web.ensure_http()
            n.run(on_idle=web.idle, idle_s=0.5)
        finally:
            web.close()

    return serve(node, body)
