"""Camera frames as JPEG: what browsers and Foxglove's CompressedImage take."""
from __future__ import annotations

import cv2
import numpy as np

from protocol import messages as m


def frame_jpeg(frame: m.CameraFrame, quality: int = 85, width_px: int | None = None) -> bytes:
    """The frame as a JPEG file; `width_px` downscales (aspect kept), never upscales.

    A JPEG frame at its own size is passed through as it came (no second loss)."""
    if frame.encoding == "jpeg" and (width_px is None or width_px >= frame.width_px):
        return bytes(frame.data)
    img = frame.image()
    if img is None:
        raise ValueError(f"camera {frame.camera} seq {frame.seq}: the JPEG data does not decode")
    if width_px is not None and width_px < img.shape[1]:
        h = max(1, round(img.shape[0] * width_px / img.shape[1]))
        img = cv2.resize(img, (width_px, h), interpolation=cv2.INTER_AREA)  # area: no aliasing on texture
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"camera {frame.camera} seq {frame.seq}: JPEG encoding failed")
    return buf.tobytes()
