"""Transcode a recording (msgpack channels) into a ROS 2 bag: MCAP with the `ros2` profile, `ros2msg`
schemas and CDR messages (rosbags' typestore: no ROS install needed), which `ros2 bag`, rviz2 (via
`ros2 bag play`), PlotJuggler, Foxglove and Rerun read.

Topics, frames and stamps are services/ros2/mapping.py's, the same the live `ros2` service
publishes. A message's MCAP log time is its header stamp, so the bag plays on the device's
timeline. The simulator's truth keys are not exported (a bag is for ROS tools, and scoring's result
carries what a user needs of it). A payload that does not decode is left out and counted.
"""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
from mcap.writer import CompressionType, Writer

import protocol
from protocol import keys
from protocol import messages as m
from protocol.codec import DecodeError, decode_any
from services.recorder import reading
from services.ros2 import types as t
from services.ros2.mapping import Ros2Mapper

LIBRARY = f"micron-export-ros2/{protocol.__version__}"


@dataclass
class Ros2ExportStats:
    messages: int = 0
    topics: Counter = field(default_factory=Counter)        # ROS topic -> messages written
    types: dict[str, str] = field(default_factory=dict)     # ROS topic -> type
    skipped: Counter = field(default_factory=Counter)       # recorded key -> payloads left out
    reasons: dict[str, str] = field(default_factory=dict)


def export_ros2(src: str | os.PathLike, dst: str | os.PathLike, jpeg_quality: int = 90,
                compression: str = "zstd", pose_hz: float = 0.0, on_progress=None) -> Ros2ExportStats:
    """Write the ROS 2 bag `dst` from the recording `src`; `pose_hz` > 0 decimates the 1 kHz poses.
    `on_progress(done, total)`: messages read of the file's total (0 when the file has no summary)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("the export must not overwrite its input")
    info = reading.info(src)
    meta, ns = info.metadata, info.namespace or keys.namespace()
    mapper = Ros2Mapper(ns, jpeg_quality=jpeg_quality,
                        pose_period_ns=int(1e9 / pose_hz) if pose_hz > 0 else 0)
    prefix = ns.strip("/") + "/"
    stats = Ros2ExportStats()
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".part")  # a failed export leaves no half file under the real name
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, compression=comp)
            w.start(profile="ros2", library=LIBRARY)
            for name, values in meta.items():
                w.add_metadata(name, dict(values))
            w.add_metadata("micron-export", {"source": str(src), "exporter": LIBRARY, "namespace": ns})
            for n_read, rec in enumerate(reading.messages(src), start=1):
                if on_progress is not None and n_read % 200 == 0:
                    on_progress(n_read, info.messages)
                rel = rec.topic[len(prefix):] if rec.topic.startswith(prefix) else rec.topic
                if keys.is_truth(rel, ns) or rel.startswith("sim/"):
                    continue
                try:
                    msg = decode_any(rec.data, m.REGISTRY, rec.topic)
                    outs = mapper.map(rel, msg, rec.log_time_ns)
                except (DecodeError, msgpack.ExtraData, ValueError) as exc:
                    stats.skipped[rec.topic] += 1
                    stats.reasons.setdefault(rec.topic, str(exc))
                    continue
                for o in outs:
                    cid = channels.get(o.topic)
                    if cid is None:
                        sid = schemas.get(o.type)
                        if sid is None:
                            sid = schemas[o.type] = w.register_schema(o.type, "ros2msg", t.msgdef(o.type).encode())
                        cid = channels[o.topic] = w.register_channel(o.topic, "cdr", sid)
                        stats.types[o.topic] = o.type
                    w.add_message(cid, log_time=o.stamp_ns, publish_time=o.stamp_ns,
                                  data=t.serialize(o.msg, o.type), sequence=stats.topics[o.topic])
                    stats.topics[o.topic] += 1
                    stats.messages += 1
            w.finish()
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return stats
