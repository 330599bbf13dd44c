"""Frames stored compressed by the recorder: lossless, in order, and raw when the encoders fall behind."""
import numpy as np
import pytest

import protocol
from protocol import messages as m
from services.recorder import frames as fr
from services.recorder import reading
from services.recorder.service import Recorder
from tests.recorder.rec_helpers import NS, T0_NS, key, pose


def _frame(seq, camera="left"):
    rng = np.random.default_rng(seq)
    img = np.clip(rng.normal(120, 2, (60, 80, 3)) + np.arange(80)[None, :, None], 0, 255).astype(np.uint8)
    return m.CameraFrame(stamp_ns=seq, seq=seq, camera=camera, width_px=80, height_px=60, encoding="bgr8",
                         data=img.tobytes())


@pytest.mark.parametrize("fmt", ["webp", "png"])
def test_encode_frame_is_lossless(fmt):
    f = _frame(3)
    out = protocol.decode(fr.encode_frame(f.encode(), fmt), m.CameraFrame)
    assert out.encoding == fmt and len(out.data) < len(f.data)
    assert np.array_equal(out.image(), f.image())
    assert (out.stamp_ns, out.seq, out.camera) == (f.stamp_ns, f.seq, f.camera)
    assert fr.encode_frame(out.encode(), fmt) is None            # already compressed: stored as it came
    assert fr.encode_frame(pose(1).encode(), fmt) is None         # not a frame


def test_order_kept_and_backlog_stored_raw(tmp_path):
    msgs = []
    for i in range(12):
        msgs += [("device/asap/pose", pose(i, i).encode()), ("device/camera/left", _frame(i).encode()),
                 ("device/camera/right", _frame(i, "right").encode())]
    for backlog, raw_expected in ((64, 0), (0, 24)):
        path = tmp_path / f"b{backlog}.mcap"
        rec = Recorder(NS, out=path, frames="webp")
        rec.encoder.max_backlog = backlog
        for j, (rel, payload) in enumerate(msgs):
            rec.on_sample(key(rel), payload, T0_NS + j)
        rec.encoder.wait_idle()
        rec.close()
        st = rec.stats()
        assert (st["frames_encoded"], st["frames_stored_raw"]) == (24 - raw_expected, raw_expected)
        got = list(reading.messages(path, log_time_order=False))
        assert [r.topic for r in got] == [key(rel) for rel, _ in msgs]
        for r, (_, payload) in zip(got, msgs):
            if "camera" in r.topic:
                a, b = protocol.decode(r.data, m.CameraFrame), protocol.decode(payload, m.CameraFrame)
                assert np.array_equal(a.image(), b.image())
                assert a.encoding == ("bgr8" if raw_expected else "webp")
            else:
                assert r.data == payload


def test_raw_keeps_frames_as_received(tmp_path):
    path = tmp_path / "raw.mcap"
    rec = Recorder(NS, out=path, frames="raw")
    payload = _frame(1).encode()
    rec.on_sample(key("device/camera/left"), payload, T0_NS)
    rec.close()
    assert [r.data for r in reading.messages(path)] == [payload]
    with pytest.raises(ValueError, match="frames"):
        Recorder(NS, out=tmp_path / "x.mcap", frames="gif")


def test_foxglove_export_passes_lossless_frames_through(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from services.export.foxglove_mcap import export_foxglove
    src, dst = tmp_path / "s.mcap", tmp_path / "f.mcap"
    rec = Recorder(NS, out=src, frames="webp")
    f = _frame(5)
    rec.on_sample(key("device/camera/left"), f.encode(), T0_NS)
    rec.encoder.wait_idle()
    rec.close()
    export_foxglove(src, dst)
    with open(dst, "rb") as fh:
        imgs = [msg for _, _, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(imgs) == 1 and imgs[0].format == "webp"
    import cv2
    out = cv2.imdecode(np.frombuffer(imgs[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(out, f.image())


def test_a_closing_file_does_not_wait_for_queued_frames(tmp_path):
    """At a session's end or SIGTERM the queue is written at once: frames not yet encoded go raw."""
    path = tmp_path / "c.mcap"
    rec = Recorder(NS, out=path, frames="webp", encoder_workers=1)
    frames = [_frame(i).encode() for i in range(20)]
    for i, payload in enumerate(frames):
        rec.on_sample(key("device/camera/left"), payload, T0_NS + i)
    rec.close()
    st = rec.stats()
    assert st["frames_encoded"] + st["frames_stored_raw"] == 20 and st["frames_stored_raw"] >= 10
    got = list(reading.messages(path))
    assert len(got) == 20
    assert all(np.array_equal(protocol.decode(r.data, m.CameraFrame).image(),
                              protocol.decode(p, m.CameraFrame).image()) for r, p in zip(got, frames))
