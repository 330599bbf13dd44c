"""`micron export --ros2`: a recording becomes a ROS 2 bag (MCAP, ros2 profile, CDR) that mcap-ros2-support
and rosbags both decode topic by topic; its CameraInfo and TF reproject the recorded 3D beam onto the
recorded 2D beam, and its TF chain composes to the recorded tip pose."""
from __future__ import annotations

import contextlib
import io
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from orchestrator.cli import main as micron
from services.ros2 import types as t
from services.ros2.mapping import topics
from tests.ros2.ros2_helpers import NS, OFFSET_MM, make_recording

P = "/" + NS


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("ros2")
    rec = make_recording(d / "session.mcap")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert micron(["export", "--ros2", str(rec.path), str(d / "ros2.mcap")]) == 0
    rec.stderr = err.getvalue()
    return rec, d / "ros2.mcap"


def _by_topic(path):
    """topic -> [(log_time_ns, decoded)] through mcap-ros2-support's decoder (the file's own schemas)."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        for _s, channel, message, decoded in make_reader(f, decoder_factories=[Ros2DecoderFactory()]).iter_decoded_messages():
            out[channel.topic].append(_M(message.log_time, decoded))
    return out


class _M:
    def __init__(self, log_time, ros_msg):
        self.log_time, self.ros_msg = log_time, ros_msg


def test_every_topic_decodes_with_mcap_ros2_and_rosbags(bag):
    rec, path = bag
    with open(path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
    assert header.profile == "ros2"
    chans = {c.topic: c for c in summary.channels.values()}
    assert all(c.message_encoding == "cdr" for c in chans.values())
    assert all(summary.schemas[c.schema_id].encoding == "ros2msg" for c in chans.values())
    expected = topics(P)
    assert set(chans) == set(expected), set(chans) ^ set(expected)   # every mapped topic has data here
    for topic, c in chans.items():
        assert summary.schemas[c.schema_id].name == expected[topic][0]

    got = _by_topic(path)
    counts = {k: len(v) for k, v in got.items()}
    assert counts[f"{P}/platform/measured_cp"] == counts["/tf"] == len(rec.poses)
    assert counts[f"{P}/camera/left/image/compressed"] == counts[f"{P}/camera/left/camera_info"] == len(rec.results)
    assert counts[f"{P}/vision/beam"] == len(rec.results)
    assert counts[f"{P}/laser/event"] == 2 and counts[f"{P}/scoring/burns"] == 1
    assert not any("truth" in k for k in counts)

    # rosbags reads the same file on its own: its MCAP storage, its CDR decoder, types from the file's schemas
    seen, states = defaultdict(int), []
    with AnyReader([path]) as br:
        conns = {c.topic: c for c in br.connections}
        assert set(conns) == set(chans)
        for conn, _ts, raw in br.messages():
            msg = br.deserialize(raw, conn.msgtype)
            seen[conn.topic] += 1
            if conn.topic == f"{P}/operating_state":
                states.append((msg.state, msg.is_homed, msg.is_busy))
    assert dict(seen) == counts
    # the device active before calibration (not homed), then calibrated and treating (busy)
    assert states == [("ENABLED", False, False), ("ENABLED", True, True)]

    first = got[f"{P}/platform/measured_cp"][0].ros_msg
    assert first.header.frame_id == "asap"
    assert np.allclose([first.pose.position.x, first.pose.position.y, first.pose.position.z],
                       rec.poses[0].platform_p_mm * 1e-3)                       # metres
    ev = [mm.ros_msg for mm in got[f"{P}/laser/event"]]
    assert ev[0].fired and ev[0].burn_id == 0 and not ev[1].fired and list(ev[1].refusals) == ["beam_invalid"]
    score = got[f"{P}/scoring/burns"][0].ros_msg
    assert score.burnt and score.error_um == 42.0
    last_markers = got[f"{P}/scene/markers"][-1].ros_msg
    burns = [mk for mk in last_markers.markers if mk.ns == "burns"][0]
    assert len(burns.points) == 1 and burns.colors[0].r == pytest.approx(0.42) and burns.colors[0].g == pytest.approx(0.58)
    assert f"left out 1 on {NS}/session/state" in rec.stderr     # the malformed payload, named


def _transforms(msgs):
    """child -> (parent, stamp_ns, 4x4 in metres) of every transform, by stamp."""
    out = defaultdict(dict)
    for mm in msgs:
        for ts in mm.ros_msg.transforms:
            tr, q = ts.transform.translation, ts.transform.rotation
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            T[:3, 3] = [tr.x, tr.y, tr.z]
            stamp = ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec
            out[ts.child_frame_id][stamp] = (ts.header.frame_id, T)
    return out


def test_camera_info_projects_the_recorded_beam_within_half_a_pixel(bag):
    rec, path = bag
    got = _by_topic(path)
    static = _transforms(got["/tf_static"])
    infos = {f"{s}": got[f"{P}/camera/{s}/camera_info"][-1].ros_msg for s in ("left", "right")}
    errs = []
    for side in ("left", "right"):
        info = infos[side]
        assert info.header.frame_id == f"camera_{side}_optical" and (info.width, info.height) == (800, 600)
        parent, T_wc = list(static[f"camera_{side}_optical"].values())[-1]
        assert parent == "asap"
        P3 = np.asarray(info.p).reshape(3, 4)
        for vr in rec.results:
            X_c = np.linalg.inv(T_wc) @ np.append(vr.beam_mm * 1e-3, 1.0)       # world (m) -> optical frame
            uvw = P3 @ X_c
            px = vr.beam_left_px if side == "left" else vr.beam_right_px
            errs.append(np.linalg.norm(uvw[:2] / uvw[2] - px))
    assert max(errs) < 0.5, errs
    assert max(errs) > 1e-4          # the recorded 2D beam is a detection, not the projection itself


def test_tf_chain_composes_to_the_recorded_tip_pose(bag):
    rec, path = bag
    got = _by_topic(path)
    tf = _transforms(got["/tf"])
    tips = {mm.ros_msg.header.stamp.sec * 1_000_000_000 + mm.ros_msg.header.stamp.nanosec: mm.ros_msg
            for mm in got[f"{P}/tip/measured_cp"]}
    assert len(tf["tip"]) == len(rec.poses)
    for pose, stamp in zip(rec.poses, sorted(tf["tip"])):
        chain = np.eye(4)
        frame = "tip"
        while frame != "asap":
            parent, T = tf[frame][stamp]
            chain = T @ chain
            frame = parent
        R = Rotation.from_quat(pose.platform_q_xyzw)
        tip_m = (pose.platform_p_mm + R.apply(OFFSET_MM)) * 1e-3      # the recorded pose and calibrated offset
        assert np.allclose(chain[:3, 3], tip_m, atol=1e-9)
        assert np.allclose(chain[:3, :3], R.as_matrix(), atol=1e-9)
        tp = tips[stamp].pose.position
        assert np.allclose([tp.x, tp.y, tp.z], tip_m, atol=1e-12)


def test_shipped_msg_files_are_the_exported_definitions():
    files = t.own_msg_files()
    assert set(files) == {t.OPERATING_STATE, t.CONTROLLER_STATE, t.LASER_EVENT, t.BURN_SCORE, t.SESSION_STATE}
    # CRTK's type hash depends only on its fields: it must be upstream's (crtk_msgs/msg/OperatingState)
    fields = [ln.split()[:2] for ln in files[t.OPERATING_STATE].read_text().splitlines() if ln and ln[0] != "#"]
    assert fields == [["std_msgs/Header", "header"], ["string", "state"], ["bool", "is_homed"], ["bool", "is_busy"]]
    cmake = (files[t.CONTROLLER_STATE].parent.parent / "CMakeLists.txt").read_text()
    assert all(f'"msg/{p.name}"' in cmake for n, p in files.items() if n.startswith("micron_msgs"))


def test_export_refuses_what_is_not_a_recording(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert micron(["export", "--ros2", str(bad), str(tmp_path / "y.mcap")]) == 2
    assert not (tmp_path / "y.mcap").exists()
