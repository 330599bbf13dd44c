"""Transcode a recording (msgpack channels) into one Foxglove reads: JSON with JSON schemas, and
the cameras as `foxglove.CompressedImage` (protobuf, Foxglove's own schema from foxglove-sdk), or as
`foxglove.CompressedVideo` (format h264) when they were recorded in the recorder's video mode, and
the 3D scene (services/foxglove/scene.py): `<ns>/3d/transforms` (FrameTransforms), `<ns>/3d/scene`
(SceneUpdate) and `<ns>/camera/<side>/calibration` (CameraCalibration), stamped at the log time
of the message that changed them, as the images are.

Each channel keeps its topic (the full key); each message keeps its log time, publish time and
sequence. A CompressedImage's `timestamp` is the log time (receive time), the timeline Foxglove plays
by; the device's `stamp_ns` stays in every JSON message that has one. A payload that does not decode
as the class its `schema` names is left out and counted (a JSON channel holds one schema); a schema
this build does not know is converted as it is into an `unknown` channel. Recordings cut short are
read up to their last whole chunk, as `micron inspect` reads them.
"""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
from foxglove import messages as fm
from mcap.writer import CompressionType, Writer

import protocol
from protocol import keys
from protocol import messages as m
from protocol.codec import DecodeError, unpack
from services.scene import images, jsonview
from services.foxglove.scene import INPUT_KEYS as SCENE_KEYS
from services.foxglove.scene import FoxgloveScene
from services.foxglove.scene import topics as scene_topics
from services.recorder import reading

IMAGE_SCHEMA = "foxglove.CompressedImage"
VIDEO_SCHEMA = "foxglove.CompressedVideo"
# Foxglove's own schemas (protobuf) this export writes: the images and the 3D scene
PROTOBUF = {IMAGE_SCHEMA: fm.CompressedImage, VIDEO_SCHEMA: fm.CompressedVideo,
            "foxglove.FrameTransforms": fm.FrameTransforms,
            "foxglove.SceneUpdate": fm.SceneUpdate, "foxglove.CameraCalibration": fm.CameraCalibration}
LIBRARY = f"micron-export/{protocol.__version__}"


@dataclass
class ExportStats:
    messages: int = 0
    images: int = 0
    scene: int = 0                                          # 3D scene messages (transforms, entities, calibrations)
    skipped: Counter = field(default_factory=Counter)      # topic -> payloads left out
    reasons: dict[str, str] = field(default_factory=dict)  # topic -> the first reason
    channels: dict[str, str] = field(default_factory=dict)  # topic -> schema name written


def _timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


class _Out:
    """The output file's schemas and channels, registered on first use."""

    def __init__(self, writer: Writer):
        self.w = writer
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, tuple[int, str]] = {}   # topic -> (channel id, schema name)

    def schema(self, name: str) -> int:
        sid = self.schemas.get(name)
        if sid is None:
            if name in PROTOBUF:
                s = PROTOBUF[name].get_schema()
                sid = self.w.register_schema(s.name, s.encoding, s.data)
            elif name == jsonview.UNKNOWN:
                sid = self.w.register_schema(name, jsonview.SCHEMA_ENCODING,
                                             jsonview.dumps(jsonview.unknown_schema()))
            else:
                sid = self.w.register_schema(name, jsonview.SCHEMA_ENCODING,
                                             jsonview.view_schema_bytes(m.REGISTRY[name]))
            self.schemas[name] = sid
        return sid

    def channel(self, topic: str, schema_name: str) -> int | None:
        """The channel of `topic`; None when it already holds another schema."""
        got = self.channels.get(topic)
        if got is None:
            encoding = "protobuf" if schema_name in PROTOBUF else jsonview.MESSAGE_ENCODING
            cid = self.w.register_channel(topic, encoding, self.schema(schema_name))
            got = self.channels[topic] = (cid, schema_name)
        return got[0] if got[1] == schema_name else None


def convert(topic: str, payload: bytes, log_time_ns: int, jpeg_quality: int) -> tuple[str, bytes]:
    """(schema name, encoded message) of one recorded payload; raises DecodeError when it is malformed."""
    obj = unpack(payload, topic)
    name = obj.get("schema") if isinstance(obj, dict) else None
    cls = m.REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        if not isinstance(obj, dict):
            raise DecodeError(topic, "<message>", f"expected a map, got {type(obj).__name__}")
        return jsonview.UNKNOWN, jsonview.dumps(jsonview.plain(obj))
    msg = cls.from_wire(obj, topic)
    if isinstance(msg, m.CameraFrame) and msg.encoding == "h264":
        # the recorder's video mode: its access units as they are (Annex B, one frame each, an IDR
        # with its SPS and PPS every second, no B-frames: what CompressedVideo asks for)
        vid = fm.CompressedVideo(timestamp=_timestamp(log_time_ns), frame_id=f"camera_{msg.camera}",
                                 data=bytes(msg.data), format="h264")
        return VIDEO_SCHEMA, vid.encode()
    if isinstance(msg, m.CameraFrame):
        fmt = msg.encoding if msg.encoding in ("png", "webp") else "jpeg"
        try:
            # lossless frames as recorded (Foxglove reads both): no decode, no second loss
            data = bytes(msg.data) if fmt != "jpeg" else images.frame_jpeg(msg, quality=jpeg_quality)
        except ValueError as exc:
            raise DecodeError(topic, "data", str(exc)) from None
        img = fm.CompressedImage(timestamp=_timestamp(log_time_ns), frame_id=f"camera_{msg.camera}",
                                 data=data, format=fmt)
        return IMAGE_SCHEMA, img.encode()
    return cls.SCHEMA, jsonview.dumps(jsonview.to_view(msg))


def export_foxglove(src: str | os.PathLike, dst: str | os.PathLike, jpeg_quality: int = 90,
                    compression: str = "zstd", on_progress=None) -> ExportStats:
    """Write `dst` from the recording `src`; returns what was written and left out.
    `on_progress(done, total)`: messages read of the file's total (0 when the file has no summary)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("the export must not overwrite its input")
    src_info = reading.info(src)
    meta, total = src_info.metadata, src_info.messages
    stats = ExportStats()
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".part")  # a failed export leaves no half file under the real name
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, compression=comp)
            w.start(profile="", library=LIBRARY)
            for name, values in meta.items():
                w.add_metadata(name, dict(values))
            w.add_metadata("micron-export", {"source": str(src), "exporter": LIBRARY})
            out = _Out(w)
            prefix = (src_info.namespace or keys.namespace()) + "/"
            scene = FoxgloveScene(prefix[:-1])
            names = {t: f"foxglove.{cls.__name__}" for t, cls in scene_topics(prefix[:-1]).items()}
            for n_read, rec in enumerate(reading.messages(src, video="keep"), 1):
                if on_progress is not None and n_read % 200 == 0:   # a callback per message would cost
                    on_progress(n_read, total)
                try:
                    schema_name, data = convert(rec.topic, rec.data, rec.log_time_ns, jpeg_quality)
                except (DecodeError, msgpack.ExtraData, ValueError) as exc:
                    stats.skipped[rec.topic] += 1
                    stats.reasons.setdefault(rec.topic, str(exc))
                    continue
                cid = out.channel(rec.topic, schema_name)
                if cid is None:
                    stats.skipped[rec.topic] += 1
                    stats.reasons.setdefault(rec.topic, f"schema {schema_name} on a channel of "
                                                        f"{out.channels[rec.topic][1]}")
                    continue
                w.add_message(cid, log_time=rec.log_time_ns, publish_time=rec.publish_time_ns, data=data,
                              sequence=rec.sequence)
                stats.messages += 1
                is_image = schema_name in (IMAGE_SCHEMA, VIDEO_SCHEMA)
                stats.images += is_image
                rel = rec.topic[len(prefix):]
                first_frame = is_image and rel.rsplit("/", 1)[-1] not in scene.scene.image_size
                if rec.topic.startswith(prefix) and (rel in SCENE_KEYS or first_frame):
                    # the 3D scene from the same message (decoded again: the view above is per key);
                    # of the frames only each camera's first, for the image size
                    msg = (m.CameraFrame if first_frame else m.REGISTRY[schema_name]).from_wire(
                        unpack(rec.data, rec.topic), rec.topic)
                    for topic, fmsg in scene.feed(rel, msg, rec.log_time_ns):
                        sid = out.channel(topic, names[topic])
                        w.add_message(sid, log_time=rec.log_time_ns, publish_time=rec.log_time_ns,
                                      data=fmsg.encode())
                        stats.scene += 1
            w.finish()
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    stats.channels = {t: s for t, (_, s) in out.channels.items()}
    return stats
