"""The frame as the detectors read it: a 4x-downsampled view made on demand, the frame's
statistics, and the pixel helpers the beam and tip detectors share. Pixel coordinates follow
OpenCV: the centre of pixel (r, c) is (u, v) = (c, r).
"""
from __future__ import annotations

import cv2
import numpy as np

DOWNSAMPLE = 4
SATURATED_MIN_DN = 180  # a flash leaves every channel of a washed-out pixel at least this bright

SPARSE_STEP = 12        # the frame-wide statistics read every 12th pixel of every 12th row (3,350)


class CoarseFrame:
    """A frame and its 4x-downsampled view, each part made only when a detector asks for it.

    The view is bilinear at 4x (each coarse pixel averages 2x2 full-resolution pixels): the spots
    searched for (beam sigma 4-6 px, tool 25 px, burns 20 px) survive it. A tracked frame needs only
    the window the beam is searched in and a sparse sample (the surface's brightness, the flash);
    the whole view's resize reads half the frame (~0.1 ms of a 1.5 ms image). Beam and tip share
    one CoarseFrame, so what they both use is made once.
    """

    def __init__(self, image_bgr: np.ndarray) -> None:
        _check_image(image_bgr)
        self.image = image_bgr
        h, w = image_bgr.shape[:2]
        self.shape = (h // DOWNSAMPLE, w // DOWNSAMPLE)
        self._small: np.ndarray | None = None
        self._sample: np.ndarray | None = None
        self._stats: dict = {}

    @property
    def small(self) -> np.ndarray:
        """The whole coarse view."""
        if self._small is None:
            self._small = cv2.resize(self.image, self.shape[::-1], interpolation=cv2.INTER_LINEAR)
        return self._small

    def region(self, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
        """small[y0:y1, x0:x1]; without the whole view, only that box is resized (coarse pixel j
        reads full-resolution pixels 4j+1 and 4j+2 alone, so the values are the same)."""
        if self._small is not None:
            return self._small[y0:y1, x0:x1]
        d = DOWNSAMPLE
        return cv2.resize(self.image[d * y0:d * y1, d * x0:d * x1], (x1 - x0, y1 - y0),
                          interpolation=cv2.INTER_LINEAR)

    def _sampled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Max channel, min channel and channel mean of every SPARSE_STEP-th pixel: plenty for a
        frame's medians and fractions."""
        if self._sample is None:
            k = SPARSE_STEP
            px = self.image[k // 2::k, k // 2::k]
            b, g, r = px[..., 0], px[..., 1], px[..., 2]
            lum = (b.astype(np.float32) + g + r) / 3.0
            self._sample = (cv2.max(cv2.max(b, g), r).ravel(), cv2.min(cv2.min(b, g), r).ravel(), lum.ravel())
        return self._sample

    def stats(self, level: int, fraction: float) -> tuple[float, bool]:
        """(brightness, saturated): the surface's typical brightness (median of the max channel,
        robust to the tool and burns), and whether the laser flash washed the frame out (at least
        `fraction` of the pixels clipped at `level` in some channel and bright in all)."""
        key = (level, fraction)
        if key not in self._stats:
            hi, lo, _ = self._sampled()
            washed = cv2.countNonZero(((hi >= level) & (lo >= SATURATED_MIN_DN)).astype(np.uint8))
            self._stats[key] = (_median(hi), bool(washed >= fraction * hi.size))
        return self._stats[key]

    @property
    def typical_lum(self) -> float:
        """Median over the frame of the channels' mean."""
        return _median(self._sampled()[2])


def _coarse_to_full(x: float) -> float:
    # cv2.resize maps output pixel j to input coordinate (j + 0.5) * s - 0.5.
    return (x + 0.5) * DOWNSAMPLE - 0.5


def _median(x: np.ndarray) -> np.ndarray | float:
    """Upper median along the first axis by one partition (np.median's extra passes cost more than
    the partition itself on these small arrays, many times per frame)."""
    k = x.shape[0] // 2
    m = np.partition(x, k, axis=0)[k]
    return float(m) if np.ndim(m) == 0 else m


def _check_image(image_bgr: np.ndarray) -> None:
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(f"expected a bgr8 image (H, W, 3) uint8, got {image_bgr.shape} {image_bgr.dtype}")


def _redness(bgr: np.ndarray) -> np.ndarray:
    """R - (G + B) / 2 as float32: high on the red beam, ~0 on white paper."""
    f = bgr.astype(np.float32)
    return f[..., 2] - 0.5 * (f[..., 0] + f[..., 1])
