"""Foxglove bridge node: the namespace live for the Foxglove app, over foxglove-sdk's WebSocket server.

    micron service foxglove [--host 127.0.0.1] [--port 8765] [--camera-fps 15] [--json-hz 100]

Open the Foxglove app, "Open connection", Foxglove WebSocket, ws://127.0.0.1:8765. Environment:
MICRON_FOXGLOVE_HOST, MICRON_FOXGLOVE_PORT, MICRON_FOXGLOVE_CAMERA_FPS, MICRON_FOXGLOVE_JSON_HZ. A port
already in use is retried every few seconds rather than fatal: a monitor must never take the rig's
services down.
"""
from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from collections import Counter

import foxglove
import foxglove.channels
import zenoh

import protocol
from protocol import graph
from protocol import keys as K
from protocol.codec import DecodeError
from services.foxglove.bridge import Bridge, relayed_keys
from services.foxglove.scene import INPUT_KEYS as SCENE_KEYS
from services.foxglove.scene import FoxgloveScene
from services.foxglove.scene import topics as scene_topics
from services.node import Node, serve

log = logging.getLogger("micron.foxglove")
RETRY_S = 5.0


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="micron service foxglove", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default=os.environ.get("MICRON_FOXGLOVE_HOST", "127.0.0.1"))
    p.add_argument("--port", type=int, default=int(os.environ.get("MICRON_FOXGLOVE_PORT", "8765")))
    p.add_argument("--camera-fps", type=float, default=float(os.environ.get("MICRON_FOXGLOVE_CAMERA_FPS", "15")),
                   help="at most this many images a second per camera (0: every frame)")
    p.add_argument("--json-hz", type=float, default=float(os.environ.get("MICRON_FOXGLOVE_JSON_HZ", "100")),
                   help="at most this many messages a second per JSON key (0: all; the pose comes at 1 kHz)")
    p.add_argument("--jpeg-quality", type=int, default=80)
    return p.parse_args(argv)


class Watch:
    """A client (un)subscribing a topic (not a tuple: Node.dispatch takes tuples for queries)."""
    __slots__ = ("topic", "delta")

    def __init__(self, topic: str, delta: int):
        self.topic, self.delta = topic, delta


class Listener(foxglove.ServerListener):
    """Hands the server's subscribe events (on its own thread) to the node's loop."""

    def __init__(self, node: Node, handler):
        self.node, self.handler = node, handler

    def on_subscribe(self, client, channel) -> None:
        self.node.inbox.put(("foxglove/subscribe", Watch(channel.topic, +1), self.handler))

    def on_unsubscribe(self, client, channel) -> None:
        self.node.inbox.put(("foxglove/subscribe", Watch(channel.topic, -1), self.handler))


class BridgeNode:
    def __init__(self, node: Node, args: argparse.Namespace):
        self.node, self.args = node, args
        names = graph.service_names()
        self.bridge = Bridge(node.ns, relayed_keys(names), camera_fps=args.camera_fps, json_hz=args.json_hz,
                             jpeg_quality=args.jpeg_quality)
        self.watchers: Counter = Counter()           # topic -> subscribed clients
        self.subs: dict[str, zenoh.Subscriber] = {}
        self.server: foxglove.WebSocketServer | None = None
        self.last_try = -1e9
        self._reject_lock = threading.Lock()
        # the 3D scene: its channels always advertised, its inputs subscribed while one is watched
        self.scene = FoxgloveScene(node.ns)
        self._scene_lock = threading.Lock()
        self.scene_channels = {t: getattr(foxglove.channels, f"{cls.__name__}Channel")(t)
                               for t, cls in scene_topics(node.ns).items()}
        self.scene_subs: list[zenoh.Subscriber] = []
        self.last_latched = 0.0

    def on_watch(self, event: Watch) -> None:
        topic, delta = event.topic, event.delta
        self.watchers[topic] = max(0, self.watchers[topic] + delta)
        if topic in self.scene_channels:
            self.watch_scene()
            return
        relay = self.bridge.by_topic.get(topic)
        if relay is None:
            return
        if self.watchers[topic] and topic not in self.subs:
            self.subs[topic] = self.node.subscribe_raw(
                relay.rel, lambda s, rel=relay.rel: self.on_sample(rel, s), keep=False)
        elif not self.watchers[topic] and topic in self.subs:
            self.subs.pop(topic).undeclare()
        self.node.stats["watched"] = sorted(self.subs)

    def watch_scene(self) -> None:
        watched = any(self.watchers[t] for t in self.scene_channels)
        if watched and not self.scene_subs:
            for rel in SCENE_KEYS:
                cls = K.spec_for(rel, self.node.ns).msg
                self.scene_subs.append(self.node.subscribe_raw(
                    rel, lambda s, rel=rel, cls=cls: self.on_scene_sample(rel, cls, s), keep=False))
            self.last_latched = 0.0
        elif not watched and self.scene_subs:
            for sub in self.scene_subs:
                sub.undeclare()
            self.scene_subs.clear()

    def on_scene_sample(self, rel: str, cls, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            msg = protocol.decode(sample.payload.to_bytes(), cls, str(sample.key_expr))
        except DecodeError as exc:
            with self._reject_lock:
                self.node.reject(str(sample.key_expr), exc)
            return
        with self._scene_lock:  # zenoh calls back on several threads; the scene is one state
            for topic, fmsg in self.scene.feed(rel, msg, now):
                self.scene_channels[topic].log(fmsg, log_time=now)

    def log_latched(self) -> None:
        """Static frames, calibrations and entities again each second, for a panel opened late."""
        if not self.scene_subs or time.monotonic() - self.last_latched < 1.0:
            return
        self.last_latched = time.monotonic()
        now = time.time_ns()
        with self._scene_lock:
            for topic, fmsg in self.scene.latched(now):
                self.scene_channels[topic].log(fmsg, log_time=now)

    def on_sample(self, rel: str, sample: zenoh.Sample) -> None:
        recv_ns = time.time_ns()
        if not self.bridge.due(rel):
            return
        try:
            self.bridge.relay(rel, sample.payload.to_bytes(), recv_ns)
        except DecodeError as exc:
            with self._reject_lock:  # several zenoh threads may reject at once
                self.node.reject(str(sample.key_expr), exc)

    def ensure_server(self) -> None:
        if self.server is not None or time.monotonic() - self.last_try < RETRY_S:
            return
        self.last_try = time.monotonic()
        try:
            self.server = foxglove.start_server(name=f"micron {self.node.ns}", host=self.args.host,
                                                port=self.args.port, server_listener=Listener(self.node, self.on_watch),
                                                capabilities=[])   # read-only: no client publish, no services
            self.node.stats["server"] = f"ws://{self.args.host}:{self.server.port}"
            log.info("foxglove: serving %d channels on ws://%s:%d", len(self.bridge.relays), self.args.host,
                     self.server.port)
        except Exception as exc:  # typically the port is in use: say so (once) and retry
            if self.node.stats.get("server") != f"not serving: {exc}":
                log.error("foxglove: cannot serve on %s:%d (%s); retrying every %.0f s", self.args.host,
                          self.args.port, exc, RETRY_S)
            self.node.stats["server"] = f"not serving: {exc}"

    def idle(self) -> None:
        self.ensure_server()
        self.log_latched()
        self.node.stats.update(self.bridge.stats())

    def close(self) -> None:
        for sub in self.subs.values():
            sub.undeclare()
        self.subs.clear()
        for sub in self.scene_subs:
            sub.undeclare()
        self.scene_subs.clear()
        for ch in self.scene_channels.values():
            ch.close()
        if self.server is not None:
            self.server.stop()
        self.bridge.close()


def main(argv: list[str]) -> int:
    args = parse(argv)
    node = Node("foxglove")
    bridge = BridgeNode(node, args)

    def body(n: Node) -> None:
        try:
            bridge.ensure_server()
            n.run(on_idle=bridge.idle, idle_s=0.5)
        finally:
            bridge.close()

    return serve(node, body)
