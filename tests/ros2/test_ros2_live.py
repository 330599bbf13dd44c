"""The live `ros2` service, as a ROS 2 node on rmw_zenoh would see it, checked with plain zenoh-python:
the rmw_zenoh key of measured_cp carries CDR that rosbags decodes to the ASAP pose the device
published (in metres), with an attachment zenoh-ext decodes; the node's and its publishers'
liveliness tokens are under @ros2_lv/**; and no ROS key is subscribed by it (read-only)."""
from __future__ import annotations

import time

import numpy as np
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from protocol import graph as svc
from protocol import messages as m
from services import zconfig
from services.ros2 import rmw
from services.ros2.node import SUBSCRIBED
from tests.conftest import service_logs

NS = "micron/rig0"
# Jazzy's published type hash of geometry_msgs/msg/PoseStamped (what `ros2 topic info -v` prints)
POSE_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
MEASURED_CP = f"0/micron/rig0/platform/measured_cp/geometry_msgs::msg::dds_::PoseStamped_/{POSE_HASH}"


def _pose(i: int) -> m.AsapPose:
    q = Rotation.from_euler("xyz", [0.1, -0.05, 0.3 + 0.01 * i]).as_quat()
    return m.AsapPose(stamp_ns=1_000_000_000 + i * 1_000_000, seq=i, platform_p_mm=np.array([1.5 + i, -2.0, 54.0]),
                      platform_q_xyzw=q, handle_p_mm=np.array([0.0, 0.0, 80.0]), handle_q_xyzw=np.array([0, 0, 0, 1.0]),
                      frame_seq=-1, frame_stamp_ns=0, lockstep=False, run_id=1, answer=True)


def test_measured_cp_on_the_rmw_zenoh_key_with_liveliness(endpoint, launch, tmp_path):
    launch(only=["ros2"], env={"MICRON_ROS2_POSE_HZ": "0"})
    got: list[zenoh.Sample] = []
    # a ROS 2 tool is a read-only viewer (the monitor identity); the poses come as the device's
    with zenoh.open(zconfig.client_config(endpoint, "monitor")) as s, \
            zenoh.open(zconfig.client_config(endpoint, "device")) as dev:
        sub = s.declare_subscriber(MEASURED_CP, got.append)
        pose_pub = dev.declare_publisher(f"{NS}/device/asap/pose")
        deadline = time.monotonic() + 30
        while not pose_pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.1)     # the service is up once it subscribes to the pose
        assert pose_pub.matching_status.matching, service_logs(tmp_path)
        sent = [_pose(i) for i in range(5)]
        for p in sent:
            pose_pub.put(p.encode())
        pose_pub.put(b"\xc1 not msgpack")             # rejected, counted, the service goes on
        pose_pub.put(_pose(5).encode())
        while len(got) < 6 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(got) == 6, f"{len(got)} samples\n{service_logs(tmp_path)}"

        tokens = [str(r.ok.key_expr) for r in s.liveliness().get("@ros2_lv/0/**", timeout=5) if r.ok is not None]

        # read-only: nothing of the service listens on a ROS key (a command topic a ROS user might try)
        probes = [s.declare_publisher(f"0/micron/rig0/{name}/geometry_msgs::msg::dds_::PoseStamped_/{POSE_HASH}")
                  for name in ("tip/servo_cp", "platform/servo_cp", "platform/measured_cp")]
        time.sleep(0.5)
        assert [p.matching_status.matching for p in probes] == [False, False, True]   # the last: our own sub
        sub.undeclare()

    ts = get_typestore(Stores.ROS2_JAZZY)      # rosbags' own Jazzy types, not the service's
    seqs = []
    for sample, p in zip(got, sent + [_pose(5)]):
        assert str(sample.key_expr) == MEASURED_CP
        msg = ts.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/PoseStamped")
        assert msg.header.frame_id == "asap"
        pos, ori = msg.pose.position, msg.pose.orientation
        assert np.allclose([pos.x, pos.y, pos.z], p.platform_p_mm * 1e-3, atol=1e-12)
        assert np.allclose([ori.x, ori.y, ori.z, ori.w], p.platform_q_xyzw, atol=1e-12)
        seq, stamp_ns, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, list[zext.UInt8]], sample.attachment)
        seqs.append(seq)
        assert len(gid) == 16 and abs(stamp_ns - time.time_ns()) < 120e9
    assert seqs == list(range(seqs[0], seqs[0] + 6))   # one sequence per publisher, the bad payload not in it
    stamps = [r.header.stamp.sec * 10**9 + r.header.stamp.nanosec
              for r in (ts.deserialize_cdr(x.payload.to_bytes(), "geometry_msgs/msg/PoseStamped") for x in got)]
    assert np.all(np.diff(stamps) == 1_000_000)        # the device's spacing, on one timeline

    parsed = [rmw.parse_token(k) for k in tokens]
    nodes = [p for p in parsed if p["kind"] == "NN"]
    assert len(nodes) == 1 and nodes[0]["node"] == "micron_ros2" and nodes[0]["namespace"] == "/"
    pubs = {p["topic"]: p for p in parsed if p["kind"] == "MP"}
    mc = pubs["/micron/rig0/platform/measured_cp"]
    assert (mc["type"], mc["hash"], mc["zid"], mc["nid"]) == \
        ("geometry_msgs::msg::dds_::PoseStamped_", POSE_HASH, nodes[0]["zid"], nodes[0]["nid"])
    assert {"/tf", "/tf_static", "/micron/rig0/tip/setpoint_cp", "/micron/rig0/operating_state",
            "/micron/rig0/camera/left/image/compressed", "/micron/rig0/camera/left/camera_info"} <= set(pubs)
    assert pubs["/micron/rig0/operating_state"]["type"] == "crtk_msgs::msg::dds_::OperatingState_"
    assert len({p["eid"] for p in pubs.values()}) == len(pubs)            # one entity id each


def test_ros2_is_declared_optional_and_reads_no_truth_key():
    decl = {s.name: s for s in svc.load()[1]}["ros2"]
    assert decl.optional and decl.command == ("micron", "service", "ros2")
    assert not [k for k in SUBSCRIBED if k.startswith("sim/")]
