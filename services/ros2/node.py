"""The `ros2` service: the rig's state as ROS 2 topics on the rig's own Zenoh router, in rmw_zenoh's
format, so a ROS 2 install with `RMW_IMPLEMENTATION=rmw_zenoh_cpp` pointed at the router sees them
(`ros2 topic list`, `ros2 topic echo /micron/rig0/platform/measured_cp`, rviz2) with no bridge of theirs.

    micron service ros2 [--domain 0] [--pose-hz 100] [--camera-fps 15]

Read-only: it subscribes to the rig's keys it shows and to no ROS key, so nothing on the ROS side
can command the device or the laser. Topics, types and frames are services/ros2/mapping.py's (the
same as `micron export --ros2`). Each publisher is announced with its liveliness token before its
first message; /tf_static, the markers and the operating state are repeated every second so that a
late `ros2 topic echo` or rviz2 gets them (the service keeps no transient-local cache).
Environment: ROS_DOMAIN_ID, MICRON_ROS2_POSE_HZ, MICRON_ROS2_CAMERA_FPS, MICRON_ROS2_NODE.
"""
from __future__ import annotations

import argparse
import logging
import os
import time

import zenoh

from protocol import keys as K
from services.node import Node, serve
from services.ros2 import rmw
from services.ros2 import types as t
from services.ros2.mapping import Ros2Mapper, RosMessage, topics

log = logging.getLogger("micron.ros2")

# The rig's keys this service reads (never a command key, never simulator truth).
SUBSCRIBED = ("device/asap/pose", "device/camera/left", "device/camera/right", "device/cmd/goal",
              "device/status", "device/laser/event", "vision/calibration", "vision/surface", "vision/result",
              "controller/state", "session/plan", "session/state", "scoring/result")
REPEAT_S = 1.0


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="micron service ros2", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    p.add_argument("--node-name", default=os.environ.get("MICRON_ROS2_NODE", "micron_ros2"))
    p.add_argument("--pose-hz", type=float, default=float(os.environ.get("MICRON_ROS2_POSE_HZ", "100")),
                   help="poses and /tf at most this often (0: every 1 kHz sample)")
    p.add_argument("--camera-fps", type=float, default=float(os.environ.get("MICRON_ROS2_CAMERA_FPS", "15")),
                   help="images at most this often per camera (0: every frame)")
    p.add_argument("--jpeg-quality", type=int, default=80)
    return p.parse_args(argv)


def qos_for(topic: str, typ: str) -> str:
    if topic == "/tf_static":
        return rmw.QOS_TF_STATIC
    if topic == "/tf":
        return rmw.QOS_TF
    if typ in (t.IMAGE, t.CAMERA_INFO):
        return rmw.QOS_SENSOR_5
    return rmw.QOS_DEFAULT_10


class Ros2Bridge:
    """Publishes the mapper's ROS messages as rmw_zenoh would."""

    def __init__(self, session: zenoh.Session, ns: str, args: argparse.Namespace):
        self.session = session
        period = lambda hz: int(1e9 / hz) if hz > 0 else 0  # noqa: E731
        self.mapper = Ros2Mapper(ns, jpeg_quality=args.jpeg_quality, pose_period_ns=period(args.pose_hz),
                                 image_period_ns=period(args.camera_fps))
        self.node_id = rmw.NodeId(domain=args.domain, zid=str(session.info.zid()), nid=0,
                                  namespace="/", name=args.node_name)
        self.tokens: list = [session.liveliness().declare_token(self.node_id.node_token())]
        self.pubs: dict[str, tuple[zenoh.Publisher, bytes]] = {}
        self.seq: dict[str, int] = {}
        self.published = 0
        self.last_repeat = 0.0
        self.stats: dict | None = None      # the node's status counters, when served by a node
        for eid, (topic, (typ, _doc)) in enumerate(sorted(topics(self.mapper.prefix).items()), start=1):
            self._declare(eid, topic, typ)

    def _declare(self, eid: int, topic: str, typ: str) -> None:
        dds, h = t.dds_name(typ), t.type_hash(typ)
        token = self.node_id.publisher_token(eid, topic, dds, h, qos_for(topic, typ))
        self.tokens.append(self.session.liveliness().declare_token(token))
        reliable = qos_for(topic, typ) != rmw.QOS_SENSOR_5
        pub = self.session.declare_publisher(
            rmw.data_key(self.node_id.domain, topic, dds, h), encoding=zenoh.Encoding("application/cdr"),
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
            congestion_control=zenoh.CongestionControl.DROP)  # a slow ROS reader must never hold the rig back
        self.pubs[topic] = (pub, rmw.gid(token))
        self.seq[topic] = 0

    def send(self, out: RosMessage) -> None:
        got = self.pubs.get(out.topic)
        if got is None:
            return
        pub, gid = got
        self.seq[out.topic] += 1
        pub.put(t.serialize(out.msg, out.type), attachment=rmw.attachment(self.seq[out.topic], time.time_ns(), gid))
        self.published += 1

    def on_message(self, rel: str, msg) -> None:
        for out in self.mapper.map(rel, msg, time.time_ns()):
            self.send(out)
        self.repeat()

    def repeat(self, force: bool = False) -> None:
        """The latched topics again, once a second."""
        now = time.monotonic()
        if not force and now - self.last_repeat < REPEAT_S:
            return
        self.last_repeat = now
        mp = self.mapper
        ns = mp.clock.now(time.time_ns())
        tfs = mp.static_transforms(ns)
        if tfs:
            self.send(RosMessage("/tf_static", t.TF, t.tf_message(tfs), ns))
        mk = mp.markers(ns, {"surface", "plan", "burns"})
        if mk:
            self.send(RosMessage(f"{mp.prefix}/scene/markers", t.MARKERS, t.cls(t.MARKERS)(markers=mk), ns))
        for o in mp.operating_state(ns, force=True):
            self.send(o)
        if self.stats is not None:
            self.stats.update(published=self.published, topics=len(self.pubs))

    def close(self) -> None:
        for pub, _ in self.pubs.values():
            pub.undeclare()
        for tok in self.tokens:
            tok.undeclare()
        self.pubs.clear()
        self.tokens.clear()


def main(argv: list[str]) -> int:
    args = parse(argv)
    node = Node("ros2")
    bridge = Ros2Bridge(node.session, node.ns, args)
    bridge.stats = node.stats

    def body(n: Node) -> None:
        for rel in SUBSCRIBED:
            n.subscribe(rel, lambda msg, rel=rel: bridge.on_message(rel, msg), K.spec_for(rel, n.ns).msg)
        log.info("ros2: %d topics on domain %d as node %s (%s)", len(bridge.pubs), args.domain, args.node_name,
                 bridge.node_id.zid)

        try:
            n.run(on_idle=bridge.repeat, idle_s=0.5)
        finally:
            bridge.close()

    return serve(node, body)
