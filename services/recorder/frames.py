"""Camera frames stored compressed: raw bgr8 frames re-encoded as WebP (lossless, the default) or PNG,
or, opt-in, as H.264 video (lossy, ~1/20 of WebP's bytes: services/recorder/video.py).

The recorder does it, not the device: encoding at the device would put ~30 ms per frame on the
lockstep's critical path and make vision, the tracker and the monitors decode every frame; here only
the recording pays, on worker threads (the encoders release the GIL). Measured on rendered 800x600
frames (docs/performance.md): raw + zstd level 1 is 0.48 of the raw size; PNG level 1 0.43 at
~30 ms per frame; WebP lossless (effort 0) 0.30 at ~30 ms; WebP effort 2 0.24 at ~150 ms.

A frame is decoded into its CameraFrame, its pixels encoded, and the message encoded again with
`encoding` set to the format: `CameraFrame.image()` returns the same pixels, bit for bit, so readers
(reprocess, replay, export) do not care. Both formats are ones Foxglove's CompressedImage reads.
Order is kept: a message waits behind the frames received before it. Encoding costs ~2 CPU s per
simulated second, as much as the device itself; when the encoders fall behind by more than
`max_backlog` frames, or when the file closes, a frame is stored raw rather than waited for (counted,
not lost). The encoder threads keep the recorder's priority: a thread at nice +10 that holds the GIL can stall
the recorder's own thread on a loaded machine (priority inversion); with niced encoders the recorder
twice missed the launcher's 8 s between SIGTERM and SIGKILL in real-time runs where a raw one did not.
Video frames of one camera are coded in order on that camera's own thread (a stream's frames depend on
each other); a frame that goes raw is simply not in the stream, which stays whole.
"""
from __future__ import annotations

import dataclasses
import io
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterator

import cv2
import numpy as np

import protocol
from protocol import messages as m

FORMATS = ("webp", "png", "raw", "video")   # video: lossy H.264, one stream per camera (video.py)
DEFAULT_FORMAT = "webp"
CAMERA_KEYS = ("device/camera/left", "device/camera/right")
PNG_LEVEL = 1        # zlib level: 3 gains 7 % in size for twice the time
WEBP_METHOD = 0      # libwebp effort: 1 gains 10 % for 3x the time


def encode_image(img: np.ndarray, fmt: str) -> bytes:
    """Lossless bytes of a bgr8 image in `fmt` ('png' or 'webp')."""
    img = np.ascontiguousarray(img)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if not ok:
            raise ValueError("PNG encoding failed")
        return buf.tobytes()
    if fmt == "webp":
        from PIL import Image   # Pillow's libwebp exposes the effort (OpenCV's has only its slowest)
        out = io.BytesIO()
        Image.fromarray(img[:, :, ::-1]).save(out, "WEBP", lossless=True, method=WEBP_METHOD, quality=0, exact=True)
        return out.getvalue()
    raise ValueError(f"frame format {fmt!r}: one of png, webp")


def raw_frame(payload: bytes, key: str) -> m.CameraFrame | None:
    """The CameraFrame in `payload` when its pixels are raw bgr8; None when they are already compressed
    or it is not a frame (the recorder then stores it as it came)."""
    try:
        frame = protocol.decode(payload, m.CameraFrame, key)
    except protocol.DecodeError:
        return None
    return frame if frame.encoding == "bgr8" else None


def encode_frame(payload: bytes, fmt: str, key: str = "device/camera") -> bytes | None:
    """The CameraFrame message in `payload` with its pixels in `fmt`; None when it is not raw bgr8
    (already compressed, or not a frame: stored as it came)."""
    frame = raw_frame(payload, key)
    if frame is None:
        return None
    data = encode_image(frame.image(), fmt)
    return dataclasses.replace(frame, encoding=fmt, data=data).encode()


@dataclasses.dataclass
class FrameStats:
    encoded: int = 0
    stored_raw: int = 0        # the encoders were too far behind
    bytes_in: int = 0
    bytes_out: int = 0
    cpu_s: float = 0.0         # encoder threads' CPU


class OrderedEncoder:
    """Frames encoded on worker threads, every message handed on in the order it was received."""

    def __init__(self, fmt: str, write: Callable[[str, bytes, int], None], workers: int = 2, max_backlog: int = 32):
        if fmt not in FORMATS or fmt == "raw":
            raise ValueError(f"frame format {fmt!r}: one of png, webp, video")
        self.fmt, self.write, self.max_backlog = fmt, write, max_backlog
        self.workers = workers
        self.video = None
        if fmt == "video":
            from services.recorder.video import FrameVideo
            self.video = FrameVideo()
        # a video stream is coded frame after frame: one thread per camera (key), made on first use
        self.pools: dict[str, ThreadPoolExecutor] = {}
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="frame-encoder")
        self.queue: deque[tuple[str, Future | bytes, int, bytes]] = deque()
        self.pending_frames = 0
        self.stats = FrameStats()

    def _pool(self, key: str) -> ThreadPoolExecutor:
        if self.video is None:
            return self.pool
        pool = self.pools.get(key)
        if pool is None:
            pool = self.pools[key] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="video-encoder")
        return pool

    def new_streams(self) -> None:
        """The next frames start new video streams (a new file opens with a keyframe); call when drained."""
        if self.video is not None:
            self.video.reset()

    def _encode(self, key: str, payload: bytes) -> bytes | None:
        t = time.thread_time()
        try:
            if self.video is not None:
                return self.video.encode_frame(payload, key)
            return encode_frame(payload, self.fmt, key)
        finally:
            self.stats.cpu_s += time.thread_time() - t   # += on a float from two threads: a statistic only

    def submit(self, key: str, payload: bytes, recv_ns: int, frame: bool) -> None:
        if frame and self.pending_frames < self.max_backlog:
            self.queue.append((key, self._pool(key).submit(self._encode, key, payload), recv_ns, payload))
            self.pending_frames += 1
        else:
            if frame:
                self.stats.stored_raw += 1
            self.queue.append((key, payload, recv_ns, payload))
        self.flush_ready()

    def _items(self, wait: bool, hurry: bool = False) -> Iterator[tuple[str, bytes, int]]:
        """Written in order: done items; with `wait`, every item (with `hurry`, frames whose encoding has
        not started are not waited for: they go raw)."""
        if hurry:
            for _, item, _, _ in self.queue:
                if isinstance(item, Future):
                    item.cancel()   # only those not started; a running one is waited for
        while self.queue:
            key, item, recv_ns, raw = self.queue[0]
            if isinstance(item, Future):
                if not wait and not item.done():
                    return
                try:
                    out = None if item.cancelled() else item.result()
                except Exception:   # an encoder failure keeps the frame as it came
                    out = None
                self.pending_frames -= 1
                if out is None:
                    self.stats.stored_raw += 1
                    out = raw
                else:
                    self.stats.encoded += 1
                    self.stats.bytes_in += len(raw)
                    self.stats.bytes_out += len(out)
                item = out
            self.queue.popleft()
            yield key, item, recv_ns

    def wait_idle(self, timeout_s: float | None = None) -> None:
        """Wait until every queued frame is encoded (nothing is written)."""
        from concurrent.futures import wait
        wait([item for _, item, _, _ in self.queue if isinstance(item, Future)], timeout=timeout_s)

    def flush_ready(self) -> None:
        for key, payload, recv_ns in self._items(wait=False):
            self.write(key, payload, recv_ns)

    def drain(self) -> None:
        """Everything queued, written now: a file closes (at a session's end or at SIGTERM, which the
        launcher follows with SIGKILL within seconds), so frames still waiting for an encoder are
        written raw rather than waited for; only encodes already running are."""
        for key, payload, recv_ns in self._items(wait=True, hurry=True):
            self.write(key, payload, recv_ns)

    def close(self) -> None:
        self.drain()
        self.pool.shutdown(wait=True)
        for pool in self.pools.values():
            pool.shutdown(wait=True)
