"""Camera frames stored as H.264 video (the recorder's opt-in `video` mode), and read back as pixels.

Each camera is one H.264 stream (libx264 through PyAV). A frame's CameraFrame keeps its stamp, seq and
camera; its `encoding` becomes `h264` and its `data` one access unit in Annex B (start codes), exactly
what Foxglove's CompressedVideo takes: no B-frames and no lookahead (x264's zerolatency tune), so each
frame in gives its access unit out at once and the recorder keeps the order it received; an IDR frame
(with its SPS and PPS) opens every stream and comes back every `gop` frames (30 with the recorder's
settings: once a second), so a viewer or a replay can start there. Lossy: the settings were chosen on
rendered and recorded frames for the size and for the beam and tip detections against raw frames
(docs/performance.md).

An access unit decodes only after the ones before it, back to its stream's last IDR, so frames are
decoded in the reader (`decoded`), not by `CameraFrame.image()`: one decoder per topic, in record
order. A frame before its stream's first IDR (a replay started between two) is left out and counted.
"""
from __future__ import annotations

import dataclasses
import fractions
import importlib
import logging
from typing import Iterable, Iterator

import cv2
import numpy as np

import protocol
from protocol import messages as m
from services.recorder.frames import raw_frame

log = logging.getLogger("micron.recorder.video")

ENCODING = "h264"            # CameraFrame.encoding of a stored access unit
FRAME_SCHEMA = m.CameraFrame.SCHEMA
_MARK = b"\xa4" + ENCODING.encode()     # msgpack's 4-character string "h264"
_HEAD_BYTES = 256


@dataclasses.dataclass(frozen=True)
class VideoSettings:
    """libx264's settings, chosen on a session's recorded frames (docs/performance.md;
    `python -m orchestrator.bench.video_bench`). The beam is found by its redness, R - (G + B) / 2,
    which is chroma alone, and the tip by its luma edges; the bytes go to the sensor's luminance noise.
    So: chroma quantised finer than H.264's offset allows (offset -12, the limit, and flat chroma
    matrices at half x264's step), no adaptive quantisation (it takes bits from the flat surface the
    beam lies on), a wide luma dead zone, the luma noise filtered before coding by an edge-keeping
    (bilateral) filter that leaves the tool's edges where they are, and an IDR a second with P-frames
    between (P-frames alone moved the beam with the flat matrices; with the finer ones they do not)."""
    preset: str = "veryfast"
    crf: float = 13.0                # x264 takes a fractional one: its quantiser steps 12 % a unit
    gop: int = 30                    # frames between IDRs (one a second). P-frames moved the beam by up to
                                     # 0.17 px with x264's flat chroma matrix (its inter chroma dead zone is
                                     # fixed); with chroma_cqm 8 they move it no more than intra frames do
    pix_fmt: str = "yuv420p"         # what browsers' H.264 decoders (Foxglove's) all take
    chroma_qp_offset: int = -12      # H.264's limit
    aq_mode: int = 0
    luma_deadzone: int = 32          # x264's maximum, inter and intra (applies with trellis off, as in veryfast)
    luma_sigma_px: float = 1.5       # the luma pre-filter's spatial sigma (0: no filter)
    luma_sigma_dn: float = 8.0       # ... and its range sigma: 4x the sensor's noise, far below an edge's step
    chroma_sigma_dn: float = 0.0     # a bilateral pre-filter of the chroma planes too (0: none): the range sigma
    chroma_cqm: int = 8              # the chroma quantisation matrices' one flat entry (16: x264's flat
                                     # default, no custom matrix); 8 halves the chroma step, as QP - 6
    threads: int = 1                 # one per camera: two cameras, two cores, no frame-thread delay
    x264_params: str = ""            # more of libx264's own options, "key=value:key=value"

    def options(self) -> dict[str, str]:
        params = f"chroma-qp-offset={self.chroma_qp_offset}:aq-mode={self.aq_mode}:" \
                 f"deadzone-inter={self.luma_deadzone}:deadzone-intra={self.luma_deadzone}"
        if self.chroma_cqm != 16:   # High profile's scaling matrices, intra and inter chroma (4x4: all 4:2:0 uses)
            flat = ",".join([str(self.chroma_cqm)] * 16)
            params += f":cqm4ic={flat}:cqm4pc={flat}"
        return {"preset": self.preset, "crf": f"{self.crf:g}", "tune": "zerolatency", "bf": "0",
                "g": str(self.gop), "keyint_min": str(self.gop), "sc_threshold": "0",
                "x264-params": params + (":" + self.x264_params if self.x264_params else "")}


DEFAULT = VideoSettings()


def _av():
    import av   # imported when video is used: a webp or raw recorder never loads libav
    return av


def nal_types(data: bytes) -> list[int]:
    """The nal_unit_type of every NAL unit in an Annex B access unit."""
    out, i, n = [], 0, len(data)
    while True:
        i = data.find(b"\x00\x00\x01", i)
        if i < 0 or i + 3 >= n:
            return out
        out.append(data[i + 3] & 0x1F)
        i += 3


def is_keyframe(data: bytes) -> bool:
    """An IDR slice (type 5) is in the access unit: a decoder can start here."""
    return 5 in nal_types(data)


class StreamEncoder:
    """One camera's H.264 stream: bgr8 images in, one Annex B access unit out for each."""

    def __init__(self, width_px: int, height_px: int, settings: VideoSettings = DEFAULT, rate_hz: int = 30):
        av = _av()
        self.settings, self.size = settings, (width_px, height_px)
        c = self.ctx = av.CodecContext.create("libx264", "w")
        c.width, c.height, c.pix_fmt = width_px, height_px, settings.pix_fmt
        c.time_base = fractions.Fraction(1, rate_hz)
        c.framerate = fractions.Fraction(rate_hz, 1)
        c.thread_count = settings.threads
        c.options = settings.options()
        self.frames = 0

    def _chroma(self, planes: np.ndarray, h: int, w: int) -> list[np.ndarray]:
        """The U and V planes, as writable views of `planes` (yuv420p: I420's rows after the luma)."""
        if planes.ndim == 3:
            return [planes[1], planes[2]]
        q = (h // 2) * (w // 2)
        flat = planes[h:].reshape(-1)
        return [flat[:q].reshape(h // 2, w // 2), flat[q:2 * q].reshape(h // 2, w // 2)]

    def encode(self, img: np.ndarray) -> bytes:
        av = _av()
        h, w = img.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"frame {w}x{h} in a {self.size[0]}x{self.size[1]} stream")
        # swscale's conversion (BT.601, studio range). Measured against a 2x2-mean conversion of
        # our own: 0.58x the bytes for the same beam and tip (its chroma codes with fewer residuals),
        # but 0.1-1.5 levels darker in blue and red once decoded (an offset no detection sees)
        planes = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24") \
            .reformat(format=self.settings.pix_fmt).to_ndarray()
        if self.settings.luma_sigma_px > 0:      # the Y plane: I420's first rows, or yuv444p's first plane
            y = planes[0] if planes.ndim == 3 else planes[:h]
            y[:] = cv2.bilateralFilter(y, 5, self.settings.luma_sigma_dn, self.settings.luma_sigma_px)
        if self.settings.chroma_sigma_dn > 0:
            for c in self._chroma(planes, h, w):
                c[:] = cv2.bilateralFilter(np.ascontiguousarray(c), 5, self.settings.chroma_sigma_dn,
                                           self.settings.luma_sigma_px or 1.5)
        frame = av.VideoFrame.from_ndarray(planes, format=self.settings.pix_fmt)
        frame.pts = self.frames
        packets = self.ctx.encode(frame)
        self.frames += 1
        if len(packets) != 1:   # zerolatency gives one per frame; anything else would break the order
            raise RuntimeError(f"libx264 gave {len(packets)} packets for one frame")
        return bytes(packets[0])


class StreamDecoder:
    """One topic's H.264 stream back to bgr8 images; None for a frame it cannot decode yet."""

    def __init__(self):
        self.ctx = _av().CodecContext.create("h264", "r")
        self.ctx.thread_count = 1     # frame threads would hold frames back: one access unit, one image
        self.started = False      # an IDR has been seen: what follows decodes

    def decode(self, data: bytes) -> np.ndarray | None:
        if not self.started:
            if not is_keyframe(data):
                return None
            self.started = True
        frames = self.ctx.decode(_av().Packet(data))
        if len(frames) != 1:
            return None
        if frames[0].format.name == "yuv420p":
            # OpenCV's BT.601 studio range: swscale's way back darkens by 1-2 levels more. (Bilinear
            # chroma instead of OpenCV's 2x2 repeat: beam p95 0.070 against 0.072 px, max 0.113 against
            # 0.091, on 150 recorded pairs: no gain.)
            return cv2.cvtColor(frames[0].to_ndarray(), cv2.COLOR_YUV2BGR_I420)
        return frames[0].to_ndarray(format="bgr24")


class FrameVideo:
    """The recorder's side: CameraFrame payloads re-encoded into their camera's stream."""

    def __init__(self, settings: VideoSettings = DEFAULT):
        try:   # at start, not in the encoder threads: there a missing codec only stored every frame raw
            importlib.import_module("av")
        except ImportError as exc:
            raise ValueError(f"frame format video needs PyAV (pip install av): {exc}") from None
        self.settings = settings
        self.streams: dict[str, StreamEncoder] = {}

    def reset(self) -> None:
        """New streams (a new file starts with an IDR). Call with no encode running."""
        self.streams.clear()

    def encode_frame(self, payload: bytes, key: str) -> bytes | None:
        """`payload`'s CameraFrame as an access unit of `key`'s stream; None when it is not a raw bgr8
        frame (stored as it came). Not thread-safe per key: one thread per camera."""
        frame = raw_frame(payload, key)
        if frame is None:
            return None
        enc = self.streams.get(key)
        if enc is None or enc.size != (frame.width_px, frame.height_px):
            enc = self.streams[key] = StreamEncoder(frame.width_px, frame.height_px, self.settings)
        try:
            data = enc.encode(frame.image())
        except Exception:
            self.streams.pop(key, None)   # the stream's state is unknown: the next frame starts a new one
            raise
        return dataclasses.replace(frame, encoding=ENCODING, data=data).encode()


@dataclasses.dataclass
class DecodeStats:
    decoded: int = 0
    left_out: int = 0          # before their stream's first IDR, or not decodable


def decoded(records: Iterable, stats: DecodeStats | None = None) -> Iterator:
    """`records` (reading.Record) with every h264 CameraFrame replaced by its decoded bgr8 frame; frames
    that cannot be decoded (no IDR before them) are left out. Everything else passes untouched."""
    decoders: dict[str, StreamDecoder] = {}
    stats = stats if stats is not None else DecodeStats()
    for rec in records:
        # the encoding field comes before the pixels: a look at the head skips every other frame cheaply
        if rec.schema != FRAME_SCHEMA or _MARK not in rec.data[:_HEAD_BYTES]:
            yield rec
            continue
        try:
            frame = protocol.decode(rec.data, m.CameraFrame, rec.topic)
        except protocol.DecodeError:
            yield rec          # the caller rejects it as it would any malformed frame
            continue
        if frame.encoding != ENCODING:
            yield rec
            continue
        dec = decoders.get(rec.topic)
        if dec is None:
            dec = decoders[rec.topic] = StreamDecoder()
        try:
            img = dec.decode(bytes(frame.data))
        except Exception as exc:   # a damaged access unit: the stream starts again at the next IDR
            log.warning("%s: frame %d not decodable (%s)", rec.topic, frame.seq, exc)
            decoders.pop(rec.topic, None)
            img = None
        if img is None or img.shape[:2] != (frame.height_px, frame.width_px):
            stats.left_out += 1
            if stats.left_out == 1:
                log.warning("%s: frames before the stream's first keyframe are left out", rec.topic)
            continue
        stats.decoded += 1
        raw = dataclasses.replace(frame, encoding="bgr8", data=np.ascontiguousarray(img).tobytes())
        yield dataclasses.replace(rec, data=raw.encode())
