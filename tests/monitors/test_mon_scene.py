"""Foxglove's 3D scene, live and exported: the bridge advertises FrameTransforms, SceneUpdate and
CameraCalibration channels whose protobuf schemas decode what it sends (a pose becomes the
asap -> handle -> platform -> tip transforms in metres; a plan, its target spheres); the export
writes the same channels."""
from __future__ import annotations

import asyncio
import base64
import json
import struct
import time

import numpy as np
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from orchestrator.cli import main as micron
from orchestrator.cli.launcher import free_port
from services import zconfig
from tests.conftest import service_logs
from tests.ros2.ros2_helpers import NS, make_recording

SCENE = {"3d/transforms": "foxglove.FrameTransforms", "3d/scene": "foxglove.SceneUpdate",
         "camera/left/calibration": "foxglove.CameraCalibration",
         "camera/right/calibration": "foxglove.CameraCalibration"}


async def _client(port: int, publish) -> dict:
    import websockets

    got: dict = {"messages": {}}
    deadline = time.monotonic() + 40
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)
    async with ws:
        channels: dict[str, dict] = {}
        while not set(SCENE) <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    channels[ch["topic"][len(NS) + 1:]] = ch
        got["channels"] = channels
        ids = {1: "3d/transforms", 2: "3d/scene"}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in ids.items()]}))
        await asyncio.sleep(1.0)        # the bridge subscribes the scene's inputs on the first watcher
        publish()
        end = time.monotonic() + 15
        tf_decode, moving = _decoder(channels["3d/transforms"]), False
        # until the pose's transforms came (the static frames come first, and again each second)
        while time.monotonic() < end and not (moving and "3d/scene" in got["messages"]):
            data = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(data, bytes) and data[0] == 1:
                sub_id, _log_ns = struct.unpack_from("<IQ", data, 1)
                got["messages"].setdefault(ids[sub_id], []).append(data[13:])
                if sub_id == 1:
                    moving |= any(t.child_frame_id == "handle" for t in tf_decode(data[13:]).transforms)
    return got


def _decoder(ch: dict):
    return DecoderFactory().decoder_for("protobuf", Schema(id=1, name=ch["schemaName"], encoding="protobuf",
                                                           data=base64.b64decode(ch["schema"])))


def test_bridge_serves_the_3d_scene_with_valid_schemas(endpoint, launch, tmp_path):
    import zenoh

    from protocol import messages as m
    from protocol.codec import decode_any
    from services.recorder import reading

    rec = make_recording(tmp_path / "session.mcap", n_poses=5)
    port = free_port()
    launch(only=["foxglove"], env={"MICRON_FOXGLOVE_PORT": str(port)})
    items = [(r.topic, r.data) for r in reading.messages(rec.path)
             if r.topic.endswith(("vision/calibration", "vision/surface", "session/plan", "device/asap/pose"))]

    # each key from the identity the router lets write it (the device's poses, vision's calibration and
    # surface, the orchestrator's plan)
    owner = {"device/asap/pose": "device", "vision/calibration": "vision", "vision/surface": "vision",
             "session/plan": "orchestrator"}
    sessions = {who: zenoh.open(zconfig.client_config(endpoint, identity=who)) for who in set(owner.values())}
    try:
        def publish():   # the poses after the rest: keys travel apart, so their order is not kept
            for topic, data in sorted(items, key=lambda x: x[0].endswith("asap/pose")):
                who = next(v for k, v in owner.items() if topic.endswith(k))
                sessions[who].put(topic, data)
                if topic.endswith("session/plan"):
                    time.sleep(0.5)
        got = asyncio.run(_client(port, publish))
    finally:
        for s in sessions.values():
            s.close()

    chans = got["channels"]
    for topic, schema in SCENE.items():
        assert chans[topic]["schemaName"] == schema and chans[topic]["encoding"] == "protobuf", chans[topic]
        assert chans[topic]["schemaEncoding"] == "protobuf"
        assert _decoder(chans[topic]) is not None, f"{topic}: the schema does not load"
    assert got["messages"].keys() >= {"3d/transforms", "3d/scene"}, service_logs(tmp_path)
    tf_decode = _decoder(chans["3d/transforms"])
    frames = {}
    for raw in got["messages"]["3d/transforms"]:
        for tf in tf_decode(raw).transforms:
            frames[tf.child_frame_id] = tf
    assert frames["handle"].parent_frame_id == "asap" and frames["tip"].parent_frame_id == "platform"
    sent = [decode_any(d, m.REGISTRY) for t, d in items if t.endswith("asap/pose")]
    h = frames["handle"].translation      # the latest relayed (the bridge caps the transforms at 100 Hz)
    assert any(np.allclose([h.x, h.y, h.z], p.handle_p_mm * 1e-3) for p in sent)     # metres
    t = frames["tip"].translation
    assert np.allclose([t.x, t.y, t.z], rec.calibration.tip_offset_mm * 1e-3)
    assert {"camera_left", "camera_right", "surface"} <= set(frames)
    scene_decode = _decoder(chans["3d/scene"])
    ents = {e.id: e for raw in got["messages"]["3d/scene"] for e in scene_decode(raw).entities}
    assert len(ents["targets"].spheres) == 3 and ents["surface"].frame_id == "surface"


def test_export_writes_the_3d_scene(tmp_path):
    rec = make_recording(tmp_path / "session.mcap")
    assert micron(["export", "--foxglove", str(rec.path), str(tmp_path / "fox.mcap")]) == 0
    with open(tmp_path / "fox.mcap", "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        chans = {c.topic: c for c in r.get_summary().channels.values()}
        schemas = r.get_summary().schemas
        for topic, schema in SCENE.items():
            assert schemas[chans[f"{NS}/{topic}"].schema_id].name == schema
        last, burns = {}, None
        for _s, ch, _msg, dec in r.iter_decoded_messages(topics=[f"{NS}/{t}" for t in SCENE]):
            last[ch.topic] = dec
            burns = next((e for e in getattr(dec, "entities", ()) if e.id == "burns"), burns)
    assert len(burns.spheres) == 1 and abs(burns.spheres[0].color.r - 0.42) < 1e-6    # scored 42 um of 100
    cal = last[f"{NS}/camera/left/calibration"]
    assert cal.frame_id == "camera_left" and (cal.width, cal.height) == (800, 600) and cal.K[0] > 1000
