"""The bridge's core (no zenoh): one Foxglove channel per key, each sample decoded, viewed, logged.

Channels are made up front from the key table, so the Foxglove app lists them before anything
flows: every published key (a `*` expanded over the declared services), but not simulator truth
(only scoring and tests read it), queries or liveliness tokens. JSON channels carry the JSON view of
their message (services/scene/jsonview.py) with its schema; the cameras are
`foxglove.CompressedImage` (JPEG), decimated to `camera_fps` because encoding costs CPU; JSON keys
are capped at `json_hz` (the 1 kHz pose and goal would cost a core in Python, beside the rig).
The node subscribes to a key only while a Foxglove client subscribes to its channel: nobody watching
costs nothing.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import foxglove
from foxglove import messages as fm
from foxglove.channels import CompressedImageChannel

import protocol
from protocol import keys as K
from protocol import messages as m
from protocol.codec import DecodeError, Message
from services.scene import images, jsonview
from services.monitor.rate import RateCap


@dataclass
class Relay:
    rel: str                  # key below the namespace
    cls: type[Message]
    channel: object           # foxglove.Channel or CompressedImageChannel
    cap: RateCap | None = None
    relayed: int = 0


def relayed_keys(service_names: list[str]) -> list[tuple[str, type[Message]]]:
    """(key below the namespace, class) of every key the bridge offers."""
    out = []
    for spec in K.KEYS:
        if spec.kind != "pub" or K.is_truth(spec.rel):
            continue
        if "*" in spec.rel.split("/"):
            out += [(spec.rel.replace("*", name), spec.msg) for name in service_names]
        else:
            out.append((spec.rel, spec.msg))
    return out


def json_schema(cls: type[Message]) -> foxglove.Schema:
    return foxglove.Schema(name=cls.SCHEMA, encoding=jsonview.SCHEMA_ENCODING, data=jsonview.view_schema_bytes(cls))


class Bridge:
    def __init__(self, ns: str, keys: list[tuple[str, type[Message]]], camera_fps: float = 15.0,
                 json_hz: float = 100.0, jpeg_quality: int = 80, context: foxglove.Context | None = None):
        self.ns = ns
        self.jpeg_quality = jpeg_quality
        self.relays: dict[str, Relay] = {}
        self.by_topic: dict[str, Relay] = {}
        for rel, cls in keys:
            topic = f"{ns}/{rel}"
            if cls is m.CameraFrame:
                ch = CompressedImageChannel(topic, context=context)
                relay = Relay(rel, cls, ch, cap=RateCap(camera_fps))
            else:
                ch = foxglove.Channel(topic, schema=json_schema(cls), message_encoding=jsonview.MESSAGE_ENCODING,
                                      context=context, metadata={"schema_version": str(cls.VERSION)})
                relay = Relay(rel, cls, ch, cap=RateCap(json_hz))
            self.relays[rel] = self.by_topic[topic] = relay

    def due(self, rel: str, now_s: float | None = None) -> bool:
        """Whether a sample on `rel` is relayed (cameras are decimated before they are even decoded)."""
        r = self.relays.get(rel)
        if r is None:
            return False
        return r.cap is None or r.cap.due(time.monotonic() if now_s is None else now_s)

    def relay(self, rel: str, payload: bytes, recv_ns: int) -> None:
        """Decode and log one sample; raises DecodeError for a malformed one (the node counts it)."""
        r = self.relays[rel]
        msg = protocol.decode(payload, r.cls, f"{self.ns}/{rel}")
        if isinstance(msg, m.CameraFrame):
            try:
                data = images.frame_jpeg(msg, quality=self.jpeg_quality)
            except ValueError as exc:
                raise DecodeError(f"{self.ns}/{rel}", "data", str(exc)) from None
            r.channel.log(fm.CompressedImage(
                timestamp=fm.Timestamp(sec=recv_ns // 1_000_000_000, nsec=recv_ns % 1_000_000_000),
                frame_id=f"camera_{msg.camera}", data=data, format="jpeg"), log_time=recv_ns)
        else:
            r.channel.log(jsonview.dumps(jsonview.to_view(msg)), log_time=recv_ns)
        r.relayed += 1

    def stats(self) -> dict:
        return {"relayed": {r.rel: r.relayed for r in self.relays.values() if r.relayed}}

    def close(self) -> None:
        for r in self.relays.values():
            r.channel.close()
