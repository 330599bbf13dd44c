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


def _record_video(path, n, session_starts=(), gop=None):
    """`n` left and right frames (and a pose between) through a video-mode recorder; new streams where
    `session_starts` says (as at the session recorder's file change); `gop`: IDRs that far apart."""
    import dataclasses
    from services.recorder import video as vid
    rec = Recorder(NS, out=path, frames="video")
    if gop is not None:
        rec.encoder.video.settings = dataclasses.replace(vid.DEFAULT, gop=gop)
    sent = []
    for i in range(n):
        if i in session_starts:
            rec.encoder.wait_idle()
            rec.encoder.drain()
            rec.encoder.new_streams()
        for cam in ("left", "right"):
            f = _frame(i, cam)
            sent.append(f)
            rec.on_sample(key(f"device/camera/{cam}"), f.encode(), T0_NS + 10 * i + (cam == "right"))
        rec.on_sample(key("device/asap/pose"), pose(i, i).encode(), T0_NS + 10 * i + 2)
    rec.encoder.wait_idle()
    rec.close()
    return rec.stats(), sent, vid


def test_video_frames_are_one_h264_stream_per_camera_read_back_as_pixels(tmp_path):
    path = tmp_path / "v.mcap"
    st, sent, vid = _record_video(path, 6, session_starts=(4,), gop=3)
    assert (st["frames_encoded"], st["frames_stored_raw"]) == (12, 0)
    kept = [protocol.decode(r.data, m.CameraFrame) for r in reading.messages(path, video="keep")
            if "camera" in r.topic]
    assert [f.encoding for f in kept] == ["h264"] * 12
    # each access unit in Annex B; an IDR with its SPS and PPS opens each camera's stream, comes back
    # every `gop` frames, and again where the streams were started anew
    keyframes = [(f.camera, f.seq) for f in kept if vid.is_keyframe(f.data)]
    assert keyframes == [("left", 0), ("right", 0), ("left", 3), ("right", 3), ("left", 4), ("right", 4)]
    assert all({7, 8, 5} <= set(vid.nal_types(f.data)) for f in kept if vid.is_keyframe(f.data))
    assert all(f.data.startswith(b"\x00\x00\x00\x01") for f in kept)
    with pytest.raises(ValueError, match="within its stream"):
        kept[0].image()
    got = list(reading.messages(path))
    frames = [protocol.decode(r.data, m.CameraFrame) for r in got if "camera" in r.topic]
    assert [r.topic.rsplit("/", 1)[1] for r in got] == ["left", "right", "pose"] * 6      # order kept
    assert [(f.camera, f.seq, f.encoding) for f in frames] == [(f.camera, f.seq, "bgr8") for f in sent]
    for a, b in zip(sent, frames):   # lossy (the noise is filtered out, blue and red ~1.5 levels
        diff = a.image().astype(float) - b.image().astype(float)     # darker), but the gradient is kept
        offset = diff.mean(axis=(0, 1))
        assert np.abs(diff).mean() < 4 and np.abs(offset).max() < 2.5
        assert np.abs(diff.mean(axis=0) - offset)[4:-4].max() < 1.5     # (the edge columns code worse)
    # a reader starting between two keyframes leaves the frames before the next one out
    start = next(r.log_time_ns for r in got if r.topic.endswith("left") and
                 protocol.decode(r.data, m.CameraFrame).seq == 1)
    later = [protocol.decode(r.data, m.CameraFrame).seq for r in reading.messages(path, start_ns=start)
             if "camera" in r.topic]
    assert later == [3, 3, 4, 4, 5, 5]


def test_foxglove_export_writes_recorded_video_as_compressed_video(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from services.export.foxglove_mcap import export_foxglove
    src, dst = tmp_path / "v.mcap", tmp_path / "f.mcap"
    _, sent, vid = _record_video(src, 3)
    stats = export_foxglove(src, dst)
    assert stats.images == 6 and not stats.skipped
    with open(dst, "rb") as fh:
        got = [(sch.name, msg) for sch, _, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages(topics=[key("device/camera/left"), key("device/camera/right")])]
    videos = [msg for name, msg in got if name == "foxglove.CompressedVideo"]
    assert len(videos) == 6 and {v.format for v in videos} == {"h264"}
    assert [v.frame_id for v in videos] == ["camera_left", "camera_right"] * 3
    # an IDR with its SPS opens each stream; the others (P-frames, within the recorder's GOP) need them
    assert all(vid.is_keyframe(v.data) and 7 in vid.nal_types(v.data) for v in videos[:2])
    assert not any(vid.is_keyframe(v.data) for v in videos[2:])
    assert not any(name == "foxglove.CompressedImage" for name, _ in got)
    # the exported access units decode, in order, to the recorded frames
    dec = vid.StreamDecoder()
    left = [dec.decode(v.data) for v in videos if v.frame_id == "camera_left"]
    assert all(img is not None and img.shape == (60, 80, 3) for img in left)
    assert np.abs(left[-1].astype(float) - sent[-2].image()).mean() < 4


def test_video_without_pyav_is_refused_at_start(monkeypatch):
    """Asked for video without the codec library, the recorder says so when it starts (in its encoder
    threads the ImportError only stored every frame raw)."""
    import importlib

    from services.recorder import video
    real = importlib.import_module
    monkeypatch.setattr(importlib, "import_module",
                        lambda name, *a: (_ for _ in ()).throw(ImportError("no av")) if name == "av" else real(name, *a))
    with pytest.raises(ValueError, match="PyAV"):
        video.FrameVideo()


def _noisy(seed, h=96, w=128):
    """A frame like a rendered one: a smooth scene, a red spot, and the sensor's 2 DN luminance noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    scene = np.stack([150 + 20 * np.sin(xx / 9.0), 160 + 15 * np.cos(yy / 7.0), np.full((h, w), 190.0)], -1)
    spot = 60 * np.exp(-((xx - 60.3) ** 2 + (yy - 45.7) ** 2) / (2 * 5.0 ** 2))
    scene[..., 2] += spot
    return np.clip(scene + rng.normal(0, 2, (h, w))[..., None], 0, 255).astype(np.uint8)


def _code(settings, imgs):
    from services.recorder import video as vid
    enc, dec = vid.StreamEncoder(imgs[0].shape[1], imgs[0].shape[0], settings), vid.StreamDecoder()
    units = [enc.encode(img) for img in imgs]
    return units, [dec.decode(u) for u in units]


def test_video_crf_may_be_fractional():
    """x264 takes crf 12.5 as it is (an int would refuse it or round it to a neighbour)."""
    import dataclasses
    from services.recorder import video as vid
    imgs = [_noisy(i) for i in range(3)]
    size = {crf: sum(map(len, _code(dataclasses.replace(vid.DEFAULT, crf=crf, gop=1), imgs)[0]))
            for crf in (12.0, 12.5, 13.0)}
    assert vid.DEFAULT.options()["crf"] == f"{vid.DEFAULT.crf:g}"
    assert size[12.0] > size[12.5] > size[13.0]


def test_video_chroma_matrix_codes_the_chroma_finer():
    """chroma_cqm 8 (the recorder's) halves the chroma step: the chroma planes (the beam's redness
    R - (G + B) / 2 is chroma alone) come back several times closer to what was coded than with x264's
    flat matrix (16), in IDR and P-frames alike."""
    import dataclasses

    import av
    from services.recorder import video as vid
    imgs = [_noisy(i) for i in range(4)]
    h = imgs[0].shape[0]
    err = {}
    for cqm in (16, 8):
        settings = dataclasses.replace(vid.DEFAULT, chroma_cqm=cqm, gop=2)
        enc, ctx = vid.StreamEncoder(imgs[0].shape[1], h, settings), av.CodecContext.create("h264", "r")
        units, err[cqm] = [], []
        for img in imgs:
            coded = av.VideoFrame.from_ndarray(img, format="bgr24").reformat(format="yuv420p").to_ndarray()
            units.append(enc.encode(img))
            back = ctx.decode(av.Packet(units[-1]))[0].to_ndarray()
            err[cqm].append(np.abs(back[h:].astype(int) - coded[h:]).mean())   # I420's U and V rows
        assert [vid.is_keyframe(u) for u in units] == [True, False, True, False]
    assert vid.DEFAULT.chroma_cqm == 8 and "cqm4pc=8," in vid.DEFAULT.options()["x264-params"]
    assert all(3 * fine < coarse for fine, coarse in zip(err[8], err[16]))
