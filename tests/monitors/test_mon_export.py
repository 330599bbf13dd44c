"""`micron export --foxglove`: a recording becomes JSON + JSON schema channels and CompressedImage,
readable by the `mcap` reader with those encodings; and every message's JSON view fits its schema."""
from __future__ import annotations

import dataclasses
import json

import cv2
import jsonschema
import msgpack
import numpy as np
import pytest
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from orchestrator.cli import main as micron
from protocol import messages as m
from services.scene import jsonview
from services.recorder.mcap_writer import SessionRecorder
from tests.foundation.test_protocol import sample


def make(cls, **fields):
    """A message of `cls` with these fields, the others from a sample: a field added to a message
    later does not break the tests that do not read it."""
    return dataclasses.replace(sample(cls), **fields)

NS = "micron/rig0"
T0_NS = 1_700_000_000_000_000_000


class JsonDecoderFactory(DecoderFactory):
    """JSON messages: the reader hands bytes, this gives objects (mcap ships no JSON decoder)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return lambda data: json.loads(data)
        return None


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_every_view_fits_its_schema(cls):
    schema = jsonview.view_schema(cls)
    jsonschema.Draft202012Validator.check_schema(schema)
    view = json.loads(jsonview.dumps(jsonview.to_view(sample(cls))))
    jsonschema.Draft202012Validator(schema).validate(view)
    wrong = dict(view, schema_version=view["schema_version"] + 1)
    assert not jsonschema.Draft202012Validator(schema).is_valid(wrong)


def test_view_turns_arrays_into_lists_of_their_shape():
    cal = sample(m.Calibration)
    view = jsonview.to_view(cal)
    assert np.allclose(np.array(view["M_left"]), cal.M_left) and np.array(view["M_left"]).shape == (3, 4)
    plan = sample(m.Plan)
    v = jsonview.to_view(plan)
    assert v["targets"][0]["schema"] == "micron.Target" and len(v["targets"][0]["p_mm"]) == 3


def _frame(seq: int, camera: str) -> tuple[m.CameraFrame, np.ndarray]:
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :, 2] = np.linspace(0, 255, 64, dtype=np.uint8)[None, :]   # a red ramp, left to right
    img[10:20, 30:40] = (255, 255, 255)
    return make(m.CameraFrame, stamp_ns=seq * 33_333_333, seq=seq, camera=camera, width_px=64, height_px=48,
                encoding="bgr8", data=img.tobytes()), img


def test_export_transcodes_a_recording(tmp_path, capsys):
    src, dst = tmp_path / "session.mcap", tmp_path / "foxglove.mcap"
    plan = sample(m.Plan)
    state = make(m.SessionState, stamp_ns=5, phase="treat", scenario="clamped", seed=1, threshold_um=100.0,
                 planned=2, burnt=1, running_mean_um=30.0, out_dir="/x", detail="")
    left, left_img = _frame(3, "left")
    jpeg_right = make(m.CameraFrame, stamp_ns=0, seq=3, camera="right", width_px=64, height_px=48,
                      encoding="jpeg", data=cv2.imencode(".jpg", left_img)[1].tobytes())
    unknown = msgpack.packb({"schema": "lab.Custom", "value": 1.5, "blob": b"\x01\x02"}, use_bin_type=True)
    items = [("session/state", state.encode()), ("session/plan", plan.encode()),
             ("device/camera/left", left.encode()), ("device/camera/right", jpeg_right.encode()),
             ("lab/custom", unknown), ("session/state", b"\xc1 not msgpack"),
             ("vision/heartbeat", sample(m.Heartbeat).encode())]
    with SessionRecorder(src, metadata={"namespace": NS}) as rec:
        for i, (rel, payload) in enumerate(items):
            rec.write(f"{NS}/{rel}", payload, T0_NS + i * 1_000_000)

    assert micron(["export", "--foxglove", str(src), str(dst)]) == 0
    out = capsys.readouterr()
    assert "6 messages (2 images)" in out.out
    assert f"left out 1 on {NS}/session/state" in out.err

    with open(dst, "rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoderFactory(), ProtobufDecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        assert all(c.message_encoding == ("protobuf" if "camera" in t or "/3d/" in t else "json")
                   for t, c in channels.items())
        assert schemas[channels[f"{NS}/device/camera/left"].schema_id].name == "foxglove.CompressedImage"
        assert schemas[channels[f"{NS}/session/state"].schema_id].encoding == "jsonschema"
        assert schemas[channels[f"{NS}/lab/custom"].schema_id].name == "unknown"
        seen = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = (message, decoded)
            if schema.encoding == "jsonschema":
                jsonschema.Draft202012Validator(json.loads(schema.data)).validate(decoded)
        assert "micron" in {md.name for md in reader.iter_metadata()}

    msg, st = seen[f"{NS}/session/state"]
    assert st["phase"] == "treat" and st["running_mean_um"] == 30.0
    assert msg.log_time == T0_NS and msg.publish_time == 5   # log time kept; publish time = the device stamp
    _, p = seen[f"{NS}/session/plan"]
    assert np.allclose(p["targets"][1]["uv_mm"], plan.targets[1].uv_mm)
    _, custom = seen[f"{NS}/lab/custom"]
    assert custom == {"schema": "lab.Custom", "value": 1.5, "blob": "AQI="}
    msg, img = seen[f"{NS}/device/camera/left"]
    assert img.format == "jpeg" and img.frame_id == "camera_left"
    assert img.timestamp.ToNanoseconds() == msg.log_time == T0_NS + 2_000_000
    back = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == left_img.shape and np.abs(back.astype(int) - left_img).mean() < 4
    _, right = seen[f"{NS}/device/camera/right"]
    assert right.data == jpeg_right.data   # a JPEG frame is passed through, not re-encoded


def test_export_refuses_what_is_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert micron(["export", "--foxglove", str(bad), str(tmp_path / "y.mcap")]) == 2
    assert micron(["export", "--foxglove", str(tmp_path / "missing.mcap"), str(tmp_path / "y.mcap")]) == 2
    assert not (tmp_path / "y.mcap").exists()
