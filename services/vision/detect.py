"""Per-image detectors: the red aiming beam and the tool tip (paper II.B, II.C.1, II.D).

Both search a 4x-downsampled copy of the frame first (cheap), then refine at full resolution in a
small window, to sub-pixel precision. Pixel coordinates follow OpenCV: the centre of pixel (r, c) is
(u, v) = (c, r). `StereoDetector` runs both on a frame pair, keeps the previous detections as search
hints, and triangulates.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import cv2
import numpy as np

from services.geometry.camera import camera_centre_mm, project, triangulate

BEAM_REASONS = ("ok", "not_found", "saturated", "low_contrast", "ambiguous")
TIP_REASONS = ("ok", "not_found", "saturated")
DOWNSAMPLE = 4
SATURATED_MIN_DN = 180  # a flash leaves every channel of a washed-out pixel at least this bright


# ---------------------------------------------------------------- shared helpers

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


# ---------------------------------------------------------------- beam

@dataclass
class BeamParams:
    sigma_px: float = 5.0             # expected spot sigma (the simulator's 4-6 px)
    min_contrast_found: float = 12.0  # redness above background (8-bit levels) to call it a spot
    min_contrast_ok: float = 25.0     # below this the spot is too dim to trust (beam on a burn);
                                      # simulator: ~55-65 on paper and retina, under 12 on a burn
    min_relative_found: float = 0.12  # redness / brightness above a dark patch's own: a dim spot
    dark_patch_fraction: float = 0.5  # a burn is darker than this share of the surface brightness
    max_candidates: int = 4           # coarse peaks examined per frame
    ambiguous_ratio: float = 0.5      # a second spot this bright relative to the first: ambiguous
    saturated_level: int = 245        # a pixel with a channel >= this (and all >= 180) is washed out
    saturated_fraction: float = 0.5   # ... and this share of such pixels means the laser fired
    hint_radius_px: float = 48.0      # search window around a hint
    occluder_fraction: float = 0.6    # dark grey pixels (tool, bare burn) below this share of the
    occluder_max_chroma: float = 40.0 # surface brightness carry no beam light and are left out
    low_albedo_fraction: float = 0.75 # so are pixels whose green+blue is below this share of the
                                      # surrounding surface's (vessels: they dim the spot)


@dataclass
class BeamDetection:
    valid: bool
    u_px: float            # NaN when there is no estimate (not_found, saturated)
    v_px: float
    reason: str            # one of BEAM_REASONS
    contrast: float        # peak redness above the local background, 8-bit levels
    area_px: float         # pixels above half the peak (about 4.35 sigma^2 for a Gaussian)

    @property
    def uv_px(self) -> np.ndarray:
        return np.array([self.u_px, self.v_px])


def _ring_kernel(sigma_px: float) -> np.ndarray:
    """Annulus 3..4.5 sigma (at least one pixel wide) as a uint8 structuring element."""
    return _ring_kernel_cached(round(float(sigma_px), 3))


@lru_cache(maxsize=8)
def _ring_kernel_cached(sigma_px: float) -> np.ndarray:
    r_out = max(4.5 * sigma_px, 3.0)
    r_in = min(3.0 * sigma_px, r_out - 1.0)
    n = int(np.ceil(r_out))
    yy, xx = np.mgrid[-n:n + 1, -n:n + 1]
    rr = np.hypot(xx, yy)
    k = ((rr >= r_in) & (rr <= r_out)).astype(np.uint8)
    k.setflags(write=False)
    return k


def _no_beam(reason: str, contrast: float = 0.0) -> BeamDetection:
    return BeamDetection(False, float("nan"), float("nan"), reason, float(contrast), 0.0)


def _spot_filter(values: np.ndarray, sigma_coarse_px: float) -> np.ndarray:
    """Centre minus the highest pixel on a ring 3-4.5 sigma out. A spot is higher than all of its
    ring; edges, lines and wedges between vessels and the tool always have a ring pixel as high as
    their centre, so they score near zero (a top-hat or mean-subtracting filter does not)."""
    v = cv2.GaussianBlur(values, (3, 3), 0)
    return v - cv2.dilate(v, _ring_kernel(sigma_coarse_px))


def _window(shape, hint_px, radius_px: float) -> tuple[np.ndarray, tuple[int, int, int, int]] | None:
    """A disc of radius_px around hint_px on the coarse grid, as a mask over its bounding box
    (y0, y1, x0, x1), or None without a hint."""
    if hint_px is None:
        return None
    cu, cv = (np.asarray(hint_px, float) + 0.5) / DOWNSAMPLE - 0.5
    r = int(np.ceil(radius_px / DOWNSAMPLE))
    iu, iv = int(round(cu)), int(round(cv))
    y0, y1 = max(iv - r, 0), min(iv + r + 1, shape[0])
    x0, x1 = max(iu - r, 0), min(iu + r + 1, shape[1])
    if y0 >= y1 or x0 >= x1:
        return np.zeros((0, 0), np.uint8), (0, 0, 0, 0)
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.circle(mask, (iu - x0, iv - y0), r, 1, -1)
    return mask, (y0, y1, x0, x1)


def detect_beam(image_bgr: np.ndarray, hint_px=None, params: BeamParams | None = None,
                frame: CoarseFrame | None = None) -> BeamDetection:
    """Find the red aiming beam: sub-pixel centre, or why not.

    hint_px (u, v): search only within hint_radius_px of it (the previous detection; the caller
    retries without a hint when that fails); if nothing is found there and the surface at the hint
    has turned dark, the beam is on the burn it just made: low_contrast. frame:
    the CoarseFrame of image_bgr, when the caller shares one with the tip detector.
    Reasons: saturated (the laser flash washed the frame out); ok / low_contrast (a spot whose
    redness above the surface is at least min_contrast_ok / only min_contrast_found); ambiguous
    (a bright spot and a second at least ambiguous_ratio as strong); low_contrast also when no
    spot stands out in absolute terms but one does, relative to brightness, on a dark burn-sized
    patch (the beam on a burn reflects little); not_found otherwise. u_px, v_px are the best
    estimate for ok, low_contrast and ambiguous, NaN otherwise.
    """
    frame = frame if frame is not None else CoarseFrame(image_bgr)
    P = params or BeamParams()
    bright, saturated = frame.stats(P.saturated_level, P.saturated_fraction)
    if saturated:
        return _no_beam("saturated")
    sig_c = P.sigma_px / DOWNSAMPLE
    window = _window(frame.shape, hint_px, P.hint_radius_px)
    if window is None:
        red = _spot_filter(_redness(frame.small), sig_c)
    else:
        # Tracking: filter only the part of the coarse frame the window (plus the ring) needs.
        mask, (y0, y1, x0, x1) = window
        red = np.full(frame.shape, -np.inf, np.float32)
        if mask.size:
            pad = _ring_kernel(sig_c).shape[0] // 2 + 2
            Y0, Y1 = max(y0 - pad, 0), min(y1 + pad, frame.shape[0])
            X0, X1 = max(x0 - pad, 0), min(x1 + pad, frame.shape[1])
            sub = _spot_filter(_redness(frame.region(Y0, Y1, X0, X1)), sig_c)[y0 - Y0:y1 - Y0, x0 - X0:x1 - X0]
            red[y0:y1, x0:x1] = np.where(mask > 0, sub, -np.inf)
    # Up to max_candidates coarse peaks, strongest first; keep those that refine to a spot with
    # enough contrast, whose background ring lies inside the image (at the border half the ring is
    # missing and any bright patch passes the spot filter).
    h_img, w_img = image_bgr.shape[:2]
    margin = 4.5 * P.sigma_px
    spots: list[tuple[float, float, float, float]] = []
    peak1 = -np.inf
    for _ in range(P.max_candidates):
        _, peak, _, loc = cv2.minMaxLoc(red)
        if not np.isfinite(peak) or peak < 0.5 * P.min_contrast_found:
            break
        if spots and peak < 0.8 * P.ambiguous_ratio * peak1:
            break  # too weak to make the first spot ambiguous
        peak1 = max(peak1, peak)
        cu, cv = _subpixel_peak(red, loc)
        cv2.circle(red, loc, int(np.ceil(4 * sig_c)), -np.inf, -1)
        u, v, contrast, area = _refine_beam(image_bgr, _coarse_to_full(cu), _coarse_to_full(cv), P, bright)
        if (contrast >= P.min_contrast_found and np.isfinite(u)
                and margin <= u <= w_img - 1 - margin and margin <= v <= h_img - 1 - margin):
            spots.append((contrast, u, v, area))
            if len(spots) == 2:
                break
    if spots:
        spots.sort(reverse=True)
        contrast, u, v, area = spots[0]
        # Dimness first: a dim beam half on a burn can show as two weak lobes.
        if contrast < P.min_contrast_ok:
            return BeamDetection(False, u, v, "low_contrast", contrast, area)
        if len(spots) > 1 and spots[1][0] >= P.ambiguous_ratio * contrast:
            return BeamDetection(False, u, v, "ambiguous", contrast, area)
        return BeamDetection(True, u, v, "ok", contrast, area)
    dim = _dim_beam(image_bgr, frame.small, bright, window, P)
    if dim is not None:
        return dim
    if hint_px is not None and _on_dark_patch(frame, hint_px, P):
        # The beam was just here and the surface under it is now dark: it sits on a (new) burn.
        return BeamDetection(False, float(hint_px[0]), float(hint_px[1]), "low_contrast",
                             max(peak1, 0.0) if np.isfinite(peak1) else 0.0, 0.0)
    return _no_beam("not_found", max(peak1, 0.0) if np.isfinite(peak1) else 0.0)


def _subpixel_peak(values: np.ndarray, loc: tuple[int, int]) -> tuple[float, float]:
    """The peak at loc (x, y) to a fraction of a coarse pixel, by a parabola through it and its two
    neighbours in each direction: the full-resolution refinement then starts within ~1 px and
    mostly needs one window instead of two."""
    x, y = loc
    out = [float(x), float(y)]
    for k, (lo, hi) in enumerate(((values[y, x - 1] if x > 0 else np.nan, values[y, x + 1] if x + 1 < values.shape[1] else np.nan),
                                  (values[y - 1, x] if y > 0 else np.nan, values[y + 1, x] if y + 1 < values.shape[0] else np.nan))):
        den = lo - 2.0 * values[y, x] + hi
        if np.isfinite(den) and den < 0:
            out[k] += float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5))
    return out[0], out[1]


def _on_dark_patch(frame: CoarseFrame, hint_px, P: BeamParams) -> bool:
    """Is the surface around hint_px much darker (mean of the channels) than the frame's?"""
    cu, cv = (np.asarray(hint_px, float) + 0.5) / DOWNSAMPLE - 0.5
    r = max(1, int(round(1.5 * P.sigma_px / DOWNSAMPLE)))
    c0, r0 = max(int(round(cu)) - r, 0), max(int(round(cv)) - r, 0)
    c1, r1 = min(int(round(cu)) + r + 1, frame.shape[1]), min(int(round(cv)) + r + 1, frame.shape[0])
    if c0 >= c1 or r0 >= r1:
        return False
    patch = frame.region(r0, r1, c0, c1).astype(np.float32)
    return float(patch.mean()) < P.dark_patch_fraction * frame.typical_lum


def _dim_beam(image_bgr, small, bright: float, window, P: BeamParams) -> BeamDetection | None:
    """The beam on a burn: on a dark, burn-sized blob (not touching the border, so not the tool),
    a spot whose redness relative to brightness stands above the blob's own (the beam scales with
    the albedo, so this ratio does not). Blobs come from the coarse view; each is measured at full
    resolution, since the spot fills much of a burn. Returns low_contrast with the estimate, or None."""
    f = small.astype(np.float32)
    lum = (f[..., 0] + f[..., 1] + f[..., 2]) / 3.0
    typical = float(np.median(lum[::3, ::3]))
    dark = (lum < P.dark_patch_fraction * typical).astype(np.uint8)
    if window is not None:
        mask, (y0, y1, x0, x1) = window
        keep = np.zeros(dark.shape, np.uint8)
        keep[y0:y1, x0:x1] = mask
        dark &= keep
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
    hs, ws = dark.shape
    h, w = image_bgr.shape[:2]
    spot_area = np.pi * (2.0 * P.sigma_px / DOWNSAMPLE) ** 2
    best = None
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        if x == 0 or y == 0 or x + bw == ws or y + bh == hs:
            continue  # the tool enters from the border; a burn lies inside
        if not (0.25 * spot_area <= area <= 25 * spot_area) or max(bw, bh) > 3 * min(bw, bh):
            continue  # not burn-like (specks, vessels)
        c0, r0 = max(x * DOWNSAMPLE - 4, 0), max(y * DOWNSAMPLE - 4, 0)
        c1, r1 = min((x + bw) * DOWNSAMPLE + 4, w), min((y + bh) * DOWNSAMPLE + 4, h)
        patch = image_bgr[r0:r1, c0:c1].astype(np.float32)
        plum = patch.mean(axis=2)
        pdark = plum < P.dark_patch_fraction * typical
        if pdark.sum() < 10:
            continue
        q = cv2.GaussianBlur((patch[..., 2] - 0.5 * (patch[..., 0] + patch[..., 1])) / (plum + 10.0), (5, 5), 1.0)
        qd = q[pdark]
        excess = float(qd.max() - np.percentile(qd, 10))
        if best is None or excess > best[0]:
            best = (excess, q, pdark, r0, c0, patch)
    if best is None or best[0] < P.min_relative_found:
        return None
    excess, q, pdark, r0, c0, patch = best
    # Centre: centroid of the relative redness above half its peak, over the burn.
    base = float(np.percentile(q[pdark], 10))
    wgt = np.where(pdark, np.maximum(q - base - 0.5 * excess, 0.0), 0.0)
    if wgt.sum() <= 0:
        return None
    vv, uu = np.mgrid[r0:r0 + q.shape[0], c0:c0 + q.shape[1]]
    u, v = float((wgt * uu).sum() / wgt.sum()), float((wgt * vv).sum() / wgt.sum())
    red = patch[..., 2] - 0.5 * (patch[..., 0] + patch[..., 1])
    contrast = float(cv2.GaussianBlur(red, (5, 5), 1.0)[pdark].max() - np.percentile(red[pdark], 10))
    return BeamDetection(False, u, v, "low_contrast", max(contrast, 0.0), float(np.count_nonzero(wgt)))


@lru_cache(maxsize=16)
def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column index grids (float32) of an h x w patch, shared between calls."""
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    gy.setflags(write=False)
    gx.setflags(write=False)
    return gy, gx


def _refine_beam(image_bgr: np.ndarray, u0: float, v0: float, P: BeamParams, bright: float):
    """Sub-pixel centre at full resolution; returns (u, v, contrast, area).

    The redness R - (G + B) / 2 above the median of a ring 3-4.5 sigma out (a constant: a fitted
    plane would extrapolate the paper's texture into the spot and pull the centre). Centre: the
    centroid of the excess over a quarter of the peak, whose support is a symmetric disc for any
    radially decreasing spot, so it is unbiased and ignores texture outside the core. Occluders
    (the tool's tip) and low-albedo surface (vessels, burns) reflect little or none of the beam
    and are left out; when they cover part of the core, a Gaussian fit to the remaining pixels
    (Guo's weighted log-parabola: linear, fast) replaces the centroid, which the missing part
    would otherwise pull away.
    """
    h, w = image_bgr.shape[:2]
    sig = P.sigma_px
    r_in, r_out = 3.0 * sig, 4.5 * sig
    half = int(np.ceil(r_out)) + 2
    u, v = u0, v0
    contrast, area = 0.0, 0.0
    nan = float("nan")
    for _ in range(2):
        c0, r0 = max(int(round(u)) - half, 0), max(int(round(v)) - half, 0)
        c1, r1 = min(int(round(u)) + half + 1, w), min(int(round(v)) + half + 1, h)
        patch = image_bgr[r0:r1, c0:c1]
        red = _redness(patch)
        hi = cv2.max(cv2.max(patch[..., 0], patch[..., 1]), patch[..., 2])
        lo = cv2.min(cv2.min(patch[..., 0], patch[..., 1]), patch[..., 2])
        occluder = (hi < P.occluder_fraction * bright) & (cv2.subtract(hi, lo) <= P.occluder_max_chroma)
        gy, gx = _grid(r1 - r0, c1 - c0)
        uu, vv = gx + np.float32(c0), gy + np.float32(r0)
        rr = np.hypot(uu - u, vv - v)
        # Low-albedo surface (a vessel, a burn's edge) reflects little of the beam and would pull
        # the centroid off it. The beam barely lifts green and blue, so their level tells the
        # albedo even under the spot.
        gb = 0.5 * (patch[..., 0].astype(np.float32) + patch[..., 1])
        annulus = (rr >= r_in) & (rr <= r_out)
        if annulus.any():
            occluder |= gb < P.low_albedo_fraction * _median(gb[annulus])
        ring = (rr >= r_in) & (rr <= r_out) & ~occluder
        core = (rr < r_in) & ~occluder
        if ring.sum() < 10 or not core.any():
            return nan, nan, 0.0, 0.0
        excess = red - _median(red[ring])
        contrast = float(np.max(np.where(core, cv2.GaussianBlur(excess, (5, 5), 1.0), -np.inf)))
        if contrast <= 0:
            return nan, nan, 0.0, 0.0
        area = float(np.count_nonzero(core & (excess > 0.5 * contrast)))
        wgt = np.where(core, np.maximum(excess - 0.25 * contrast, 0.0), 0.0)
        s = float(wgt.sum())
        if s <= 0:
            return nan, nan, contrast, area
        nu, nv = float((wgt * uu).sum() / s), float((wgt * vv).sum() / s)
        moved = np.hypot(nu - u, nv - v)
        u, v = nu, nv
        if moved < 0.5:  # re-centring the window by less changes nothing that matters
            break
    hidden = (np.hypot(uu - u, vv - v) < 2.0 * sig) & occluder
    if hidden.any():
        sel = core & (np.hypot(uu - u, vv - v) < 2.5 * sig) & (excess > 0.2 * contrast)
        fit = _gauss_centre(uu, vv, excess, sel, u, v)
        if fit is not None:
            fu, fv, fsig = fit
            if np.hypot(fu - u, fv - v) < sig and 0.5 * sig < fsig < 2.0 * sig:
                u, v = fu, fv
    return float(u), float(v), contrast, area


def _gauss_centre(uu, vv, excess, sel, u, v):
    """Centre and sigma of an isotropic Gaussian fitted to excess[sel] (Guo 2011: ln y is a
    parabola, least squares weighted by y^2). None if the fit is degenerate."""
    y = excess[sel].astype(np.float64)
    if y.size < 8:
        return None
    x1 = uu[sel] - u
    x2 = vv[sel] - v
    A = np.column_stack([np.ones_like(y), x1, x2, x1 * x1 + x2 * x2]) * y[:, None]
    coef, *_ = np.linalg.lstsq(A, np.log(y) * y, rcond=None)
    d = coef[3]
    if not d < 0:
        return None
    return u - coef[1] / (2 * d), v - coef[2] / (2 * d), float(np.sqrt(-1.0 / (2 * d)))


# ---------------------------------------------------------------- tip

@dataclass
class TipParams:
    dark_fraction: float = 0.6     # tool pixels are darker than this share of the surface's brightness
    grey_max_chroma: float = 40.0  # and grey: max - min channel at most this (vessels are red)
    width_px: float = 25.0         # nominal shaft width, for the search corridor
    min_length_px: float = 40.0    # a tool component is at least this long (burns: ~21 px) ...
    min_elongation: float = 1.4    # ... and longer than wide (burns are round), and not lying
                                   # along the border it touches (a burn cut by the border does)
    # The shaft's end seen from above: a half-ellipse centred on the tip, semi-axis along the shaft
    # = end_aspect x half width (0: square end at the tip; 1: semicircle). A flat end face viewed
    # at angle a to the probe axis gives |cos a|: about cos 25 deg = 0.9 for this rig; see
    # end_aspect_for_axis to compute it per frame from the probe's 3D axis.
    end_aspect: float = 0.9
    corridor_length_px: float = 120.0  # shaft length behind the tip used for axis and width
    saturated_level: int = 245
    saturated_fraction: float = 0.5
    hint_radius_px: float = 60.0
    track_px: float = 25.0         # tracking from the previous tip is trusted up to this move
    # Every pass after the first (and a tracked frame's first) starts its strip this far past where
    # a square end of the same area would end (the end cap's apex is ~2.4 px past it), so the cut
    # lies ~5 px behind the tip: the mass beyond it sums fewer noisy slices than a cut further back,
    # and it stays behind the cap for starts a few px off. Mean tip error on a clamped
    # hardware_sim sweep: 0.085 px (0.087 with a 4.5 px lead; 0.136 with the strip starting at the
    # tip, the cut 19 px back). Independent of end_aspect, so tip_px_with_aspect stays exact.
    strip_lead_px: float = 6.5


@dataclass
class TipDetection:
    valid: bool
    u_px: float            # NaN when not found
    v_px: float
    reason: str            # one of TIP_REASONS
    axis: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # unit, shaft toward the tip
    width_px: float = float("nan")  # measured shaft width
    tool_level: float = float("nan")  # the shaft's brightness (8-bit), reused when tracking
    end_aspect: float = float("nan")  # the TipParams.end_aspect the tip was computed with

    @property
    def uv_px(self) -> np.ndarray:
        return np.array([self.u_px, self.v_px])


def _no_tip(reason: str) -> TipDetection:
    return TipDetection(False, float("nan"), float("nan"), reason)


def _tool_mask(bgr: np.ndarray, bright: float, P: TipParams) -> np.ndarray:
    b, g, r = bgr[..., 0], bgr[..., 1], bgr[..., 2]
    hi = cv2.max(cv2.max(b, g), r)
    lo = cv2.min(cv2.min(b, g), r)
    chroma = cv2.subtract(hi, lo)
    return ((hi < P.dark_fraction * bright) & (chroma <= P.grey_max_chroma)).astype(np.uint8)


def detect_tip(image_bgr: np.ndarray, hint=None, params: TipParams | None = None,
               frame: CoarseFrame | None = None) -> TipDetection:
    """Find the tool tip: the far end, from the image border, of the dark grey shaft.

    The shaft is the dark grey connected component that touches the border and is elongated (burns
    are round and rarely touch the border). hint: the previous TipDetection (tracking: refine
    straight from its position and axis, falling back to the full search if the tip moved too far),
    or a pixel (u, v) (prefer the component passing nearest it). frame: the CoarseFrame of
    image_bgr, when the caller shares one with the beam detector.
    """
    frame = frame if frame is not None else CoarseFrame(image_bgr)
    P = params or TipParams()
    bright, saturated = frame.stats(P.saturated_level, P.saturated_fraction)
    if saturated:
        return _no_tip("saturated")
    hint_px = None
    if isinstance(hint, TipDetection):
        if hint.valid and np.isfinite(hint.tool_level):
            # the strip starts where a second pass would start for last frame's tip
            square_end = hint.uv_px + hint.axis * (np.pi * hint.width_px * hint.end_aspect / 8)
            tracked = _refine_tip(image_bgr, square_end + hint.axis * P.strip_lead_px, hint.axis, bright,
                                  hint.tool_level, P)
            if (tracked.valid and np.hypot(tracked.u_px - hint.u_px, tracked.v_px - hint.v_px) < P.track_px
                    and abs(tracked.width_px / hint.width_px - 1.0) < 0.25):
                return tracked
            hint_px = hint.uv_px
    elif hint is not None:
        hint_px = hint
    small = frame.small
    mask = _tool_mask(small, bright, P)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    hs, ws = mask.shape
    best = None
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        if not (x == 0 or y == 0 or x + bw == ws or y + bh == hs):
            continue
        if max(bw, bh) * DOWNSAMPLE < P.min_length_px:
            continue
        ys, xs = np.nonzero(labels[y:y + bh, x:x + bw] == k)
        pts = np.column_stack([xs + x, ys + y]).astype(np.float32)
        evals, evecs = np.linalg.eigh(np.cov(pts.T))
        if evals[0] <= 0 or np.sqrt(evals[1] / evals[0]) < P.min_elongation:
            continue
        major = evecs[:, 1]
        along_border = [abs(major[1]) if (x == 0 or x + bw == ws) else 0.0,   # left/right: along v
                        abs(major[0]) if (y == 0 or y + bh == hs) else 0.0]   # top/bottom: along u
        if np.sqrt(evals[1] / evals[0]) < 2.5 and max(along_border) > np.cos(np.deg2rad(30)):
            continue
        score = float(area)
        if hint_px is not None:
            # Prefer a component passing near the previous tip (nearest first), else the largest.
            hc = (np.asarray(hint_px, float) + 0.5) / DOWNSAMPLE - 0.5
            dmin = float(np.min(np.hypot(pts[:, 0] - hc[0], pts[:, 1] - hc[1]))) * DOWNSAMPLE
            if dmin <= P.hint_radius_px:
                score = 1e9 - dmin
        if best is None or score > best[0]:
            best = (score, pts, evecs[:, 1])
    if best is None:
        return _no_tip("not_found")
    _, pts, axis = best
    # Orient the axis from the border into the image: the tip is the extreme farther from the border.
    on_border = (pts[:, 0] == 0) | (pts[:, 1] == 0) | (pts[:, 0] == ws - 1) | (pts[:, 1] == hs - 1)
    entry = pts[on_border].mean(axis=0) if on_border.any() else pts.mean(axis=0)
    s = (pts - entry) @ axis
    if np.abs(s.min()) > np.abs(s.max()):
        axis, s = -axis, -s
    tip_coarse = entry + axis * s.max()
    tip0 = np.array([_coarse_to_full(tip_coarse[0]), _coarse_to_full(tip_coarse[1])])
    tool_level = float(np.median(cv2.max(cv2.max(small[..., 0], small[..., 1]), small[..., 2])[
        pts[:, 1].astype(int), pts[:, 0].astype(int)]))
    return _refine_tip(image_bgr, tip0, axis.astype(np.float64), bright, tool_level, P)


def _line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope and intercept of y = slope * x + intercept (closed form, no overhead)."""
    xm, ym = float(x.mean()), float(y.mean())
    dx = x - xm
    sxx = float(dx @ dx)
    slope = float(dx @ (y - ym)) / sxx if sxx > 0 else 0.0
    return slope, ym - slope * xm


def _strip(image_bgr: np.ndarray, origin: np.ndarray, a: np.ndarray, s0: float, n_s: int,
           half_t: int) -> tuple[np.ndarray, np.ndarray]:
    """The image resampled (bilinear) on a grid aligned with the shaft: column j is s = s0 + j along
    axis a from origin, row i is t = i - half_t across it. Also which samples lie in the image."""
    n = np.array([-a[1], a[0]])
    M = np.array([[a[0], n[0], origin[0] + s0 * a[0] - half_t * n[0]],
                  [a[1], n[1], origin[1] + s0 * a[1] - half_t * n[1]]])
    size = (n_s, 2 * half_t + 1)
    strip = cv2.warpAffine(image_bgr, M, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REPLICATE)
    h, w = image_bgr.shape[:2]
    corners = np.array([[0, 0, 1], [size[0] - 1, 0, 1], [0, size[1] - 1, 1], [size[0] - 1, size[1] - 1, 1]]) @ M.T
    if corners.min() >= 0 and corners[:, 0].max() <= w - 1 and corners[:, 1].max() <= h - 1:
        return strip, np.ones(size[::-1], bool)  # the usual case: all of it in view
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    uu = M[0, 0] * xx + M[0, 1] * yy + M[0, 2]
    vv = M[1, 0] * xx + M[1, 1] * yy + M[1, 2]
    return strip, (uu >= 0) & (uu <= w - 1) & (vv >= 0) & (vv <= h - 1)


def _coverage(strip: np.ndarray, shaft: np.ndarray, t: np.ndarray, half_width: float) -> np.ndarray | None:
    """The tool's coverage of each strip sample: 1 well inside the shaft; on its rim, the colour
    unmixed between the surface's colour and the shaft's rim colour, so anti-aliased edges get
    their fractions on any surface (the polished shaft's bright stripe lies inside and does not
    matter). Rim samples off that mixing line (vessels, burns, the beam) and samples away from the
    shaft get 0. t: each row's offset across the shaft (the bands are rows of the strip)."""
    at = np.abs(t)
    inner_rows = at < half_width - 3.0
    far_rows = at >= half_width + 4.0
    limb_rows = (at > half_width - 4.5) & (at < half_width - 1.5)
    limb = shaft[limb_rows] > 0
    if np.count_nonzero(far_rows) * strip.shape[1] < 20 or np.count_nonzero(limb) < 10:
        return None
    # (strip is uint8: only the samples used are made float)
    surface = _median(strip[far_rows].reshape(-1, 3)[::3]).astype(np.float32)  # a third is plenty
    tool = _median(strip[limb_rows][limb]).astype(np.float32)
    diff = surface - tool
    n2 = float(diff @ diff)
    if n2 < 100.0:  # tool and surface indistinguishable
        return None
    inner = shaft.astype(bool)
    inner &= inner_rows[:, None]
    rim = cv2.dilate(shaft, np.ones((5, 5), np.uint8)).astype(bool)
    rim &= ~inner
    c = inner.astype(np.float32)
    dp = surface - strip[rim]                 # only the rim needs unmixing
    ci = dp @ diff / n2
    resid2 = np.einsum("ij,ij->i", dp, dp) - ci * ci * n2
    ci = np.clip(ci, 0.0, 1.0)
    ci[resid2 > max(0.0625 * n2, 225.0)] = 0.0  # off the mixing line by > max(|diff| / 4, 15)
    c[rim] = ci
    return c


def _refine_tip(image_bgr, tip0, axis, bright, tool_level, P: TipParams, passes: int = 2) -> TipDetection:
    """Sub-pixel tip at full resolution, from the shaft resampled into a strip along its axis.

    Each strip column is a 1 px slice across the shaft: its coverage sum is the local width and
    its coverage-weighted mean the centre. The axis is a line fitted to the centres of slices of
    normal width (a burn under the shaft widens its slices, which are left out); the end comes from
    the coverage mass beyond a cut: the shaft up to the tip (w * L) plus the end cap, a
    half-ellipse (pi w^2 end_aspect / 8), divided by the width. passes: strips resampled; each
    after the first is laid on the previous pass's axis and tip, so the strip is centred on the
    shaft whether the start came from the coarse search (~2 px off) or from last frame's tip (off
    by the tool's motion: an off-centre strip cuts the shaft's rim unevenly, 2 px of lag at 9 px
    per frame when only one pass ran).
    """
    h_img, w_img = image_bgr.shape[:2]
    origin = np.asarray(tip0, dtype=np.float64).copy()
    a = np.asarray(axis, dtype=np.float64)
    width = float(P.width_px)
    for _ in range(passes):
        found = _tip_pass(image_bgr, origin, a, width, bright, tool_level, P)
        if found is None:
            return _no_tip("not_found")
        a, width, tip, square_end = found
        if not (0 <= tip[0] <= w_img - 1 and 0 <= tip[1] <= h_img - 1) or width < 0.3 * P.width_px:
            return _no_tip("not_found")
        origin = square_end + a * P.strip_lead_px
    return TipDetection(True, float(tip[0]), float(tip[1]), "ok", a, width, tool_level, P.end_aspect)


def _tip_pass(image_bgr, origin, a, width, bright, tool_level, P: TipParams):
    """One strip laid from `origin` back along -a: (axis, width at the tip, tip, square end), on
    the fitted centre line, or None when no shaft ends in the strip. The square end is where a
    flat-ended shaft of the same area would end (the tip plus pi w end_aspect / 8)."""
    h_img, w_img = image_bgr.shape[:2]
    # Near the image border less shaft is visible: shorten the cut and the slab to what is there.
    with np.errstate(divide="ignore"):
        steps = [(-origin[i] / -a[i]) if -a[i] < 0 else ((lim - 1 - origin[i]) / -a[i]) if -a[i] > 0
                 else np.inf for i, lim in ((0, w_img), (1, h_img))]
    visible = float(min(steps))  # shaft length in view behind the start
    cut_back = float(np.clip(visible - 16.0, 0.75 * P.width_px, 0.8 * P.width_px))
    L = int(min(P.corridor_length_px, max(visible - 2.0, cut_back + 8.0)))
    ahead = int(P.width_px + 8)
    half_t = int(P.width_px / 2 + 8)
    j_ref = int(round(L - cut_back))  # column j spans s0 + j +- 0.5; the cut is at a boundary
    t = np.arange(2 * half_t + 1, dtype=np.float32) - half_t   # each row's offset across the shaft
    strip, inside = _strip(image_bgr, origin, a, -float(L), L + ahead, half_t)
    hi = cv2.max(cv2.max(strip[..., 0], strip[..., 1]), strip[..., 2])
    lo = cv2.min(cv2.min(strip[..., 0], strip[..., 1]), strip[..., 2])
    dark = hi < 0.5 * (bright + tool_level)
    dark &= cv2.subtract(hi, lo) <= P.grey_max_chroma  # red vessels and the beam are not the tool
    dark &= inside
    # Keep only the dark component that holds the shaft (separate burns are other blobs).
    _, labels = cv2.connectedComponents(dark.astype(np.uint8), connectivity=8)
    probe_j = max(int(L - min(1.2 * P.width_px, max(visible - 3.0, 0.0))), 0)
    lab = labels[half_t, probe_j]
    if lab == 0:
        col = labels[:, probe_j]
        if not col.any():
            return None
        lab = col[np.argmin(np.where(col > 0, np.abs(np.arange(col.size) - half_t), 10 ** 6))]
    shaft = (labels == lab).astype(np.uint8)
    D = _coverage(strip, shaft, t, width / 2)
    if D is None:
        return None
    D[~inside] = 0.0
    W = D.sum(axis=0)
    T = t @ D
    complete = inside.all(axis=0)
    slab = np.zeros(L + ahead, bool)
    slab[max(j_ref - 80, 0):j_ref] = True
    ok = slab & complete & (W > 0)
    if ok.sum() < 3:
        return None
    w_med = _median(W[ok])
    normal = ok & (np.abs(W - w_med) <= 0.1 * w_med)
    if normal.sum() < 3:
        return None
    width = float(np.mean(W[normal]))
    s_cols = np.arange(L + ahead, dtype=np.float64) - L
    beta, alpha = _line_fit(s_cols[normal], T[normal] / W[normal])
    # Move the axis onto the fitted centre line (the mass along it changes only to second order in
    # the small rotation).
    n_vec = np.array([-a[1], a[0]])
    origin = origin + alpha * n_vec
    a = a + beta * n_vec
    a /= np.linalg.norm(a)
    if W[-3:].max() > 0.2 * width:
        return None  # the shaft runs on past the strip: the start was far off
    s_ref = -float(L) + j_ref - 0.5
    # The shaft widens away from the tip (its far end is nearer the cameras: ~0.004 px per px
    # here), enough to bias the length by ~0.3 px if ignored. Fit the width as a line in s over a
    # long slab and integrate it past the cut.
    slope, w_cut = 0.0, width
    if normal.sum() >= 30:
        slope, w_cut = _line_fit(s_cols[normal] - s_ref, W[normal])
    s_beyond = s_cols[j_ref:] - s_ref
    # Slices beyond the cut count at most a little over the width, so a burn touching the shaft's
    # side near the tip does not lengthen it.
    mass = float(np.minimum(W[j_ref:], 1.15 * (w_cut + slope * s_beyond)).sum())
    # mass = integral of w(s) from the cut to the tip + the half-ellipse beyond the tip,
    # pi/2 * (w_tip/2) * (end_aspect * w_tip/2); the taper is small, so a few fixed-point steps.
    length = (mass - np.pi * w_cut ** 2 * P.end_aspect / 8) / w_cut
    for _ in range(3):
        w_tip = w_cut + slope * length
        length = (mass - np.pi * w_tip ** 2 * P.end_aspect / 8 - 0.5 * slope * length ** 2) / w_cut
    return a, float(w_cut + slope * length), origin + a * (s_ref + length), origin + a * (s_ref + mass / w_cut)


def end_aspect_for_axis(axis_3d: np.ndarray, camera_centre: np.ndarray | None = None,
                        tip_mm: np.ndarray | None = None) -> float:
    """TipParams.end_aspect for a probe along axis_3d: |cos| of the angle between the probe and
    the line of sight (straight down, -z, when the camera is not known)."""
    a = np.asarray(axis_3d, dtype=np.float64)
    a = a / np.linalg.norm(a)
    if camera_centre is None or tip_mm is None:
        view = np.array([0.0, 0.0, -1.0])
    else:
        view = np.asarray(tip_mm, dtype=np.float64) - np.asarray(camera_centre, dtype=np.float64)
        view /= np.linalg.norm(view)
    return float(abs(view @ a))


def tip_px_with_aspect(tip: TipDetection, end_aspect: float) -> np.ndarray:
    """The tip pixel as detect_tip would give it with another end_aspect, without re-running it.

    The end-cap model only moves the tip along the shaft: by pi * width / 8 per unit of aspect.
    Use it when the probe's 3D axis is known only later, e.g. to build calibration data from
    frames detected with the default: tip_px_with_aspect(t, end_aspect_for_axis(R @ [0, 0, 1]))
    with R the ASAP platform rotation of that frame. (On hardware_sim, a fixed 0.9 instead of the
    per-frame aspect biases the calibrated offset by ~130 um; the per-frame one gives 5-13 um.)
    """
    if not tip.valid:
        return tip.uv_px
    return tip.uv_px - tip.axis * (np.pi * tip.width_px / 8.0) * (end_aspect - tip.end_aspect)


def tool_axis_from_images(M_left: np.ndarray, M_right: np.ndarray, tip_left: TipDetection,
                          tip_right: TipDetection, min_plane_angle_deg: float = 3.0) -> np.ndarray | None:
    """The probe's 3D direction (unit, toward the tip) from the shaft's image lines: each line
    back-projects to a plane through its camera, and the probe lies on both planes."""
    if not (tip_left.valid and tip_right.valid):
        return None
    planes = []
    for M, t in ((M_left, tip_left), (M_right, tip_right)):
        p = np.array([t.u_px, t.v_px, 1.0])
        q = np.array([t.u_px + t.axis[0], t.v_px + t.axis[1], 1.0])
        planes.append(np.asarray(M, dtype=np.float64).T @ np.cross(p, q))
    n_l, n_r = planes[0][:3], planes[1][:3]
    d = np.cross(n_l / np.linalg.norm(n_l), n_r / np.linalg.norm(n_r))
    if np.linalg.norm(d) < np.sin(np.deg2rad(min_plane_angle_deg)):
        return None  # the shaft lies near an epipolar plane: the two planes nearly coincide
    d /= np.linalg.norm(d)
    # Orient it like the left image's axis (border -> tip).
    X = triangulate(M_left, M_right, tip_left.uv_px, tip_right.uv_px)[0]
    step = project(M_left, X + d)[0] - project(M_left, X)[0]
    return d if step @ tip_left.axis > 0 else -d


# ---------------------------------------------------------------- both images

@dataclass
class PairDetection:
    beam_left: BeamDetection
    beam_right: BeamDetection
    tip_left: TipDetection
    tip_right: TipDetection
    beam_mm: np.ndarray | None     # triangulated when both beams are valid and cameras are known
    tip_mm: np.ndarray | None

    @property
    def beam_valid(self) -> bool:
        return self.beam_left.valid and self.beam_right.valid

    @property
    def beam_reason(self) -> str:
        """'ok', or the first image's reason for failing (left before right)."""
        for b in (self.beam_left, self.beam_right):
            if not b.valid:
                return b.reason
        return "ok"

    @property
    def tip_valid(self) -> bool:
        return self.tip_left.valid and self.tip_right.valid


class StereoDetector:
    """Beam and tip in both images of a pair, searched near the previous detections first."""

    def __init__(self, M_left: np.ndarray | None = None, M_right: np.ndarray | None = None,
                 beam_params: BeamParams | None = None, tip_params: TipParams | None = None):
        self.M_left, self.M_right = M_left, M_right
        self._centres = [None if M is None else camera_centre_mm(M) for M in (M_left, M_right)]
        self.beam_params = beam_params or BeamParams()
        self.tip_params = tip_params or TipParams()
        self.reset()

    def reset(self) -> None:
        """Forget the previous detections (search whole frames next time)."""
        self._beam_hint: list = [None, None]
        self._tip_hint: list = [None, None]
        self._tip_mm: np.ndarray | None = None
        self._axis_3d: np.ndarray | None = None

    def _one(self, image: np.ndarray, side: int, tip_params: TipParams) -> tuple[BeamDetection, TipDetection]:
        frame = CoarseFrame(image)
        if self._beam_hint[side] is not None:
            beam = detect_beam(image, self._beam_hint[side], self.beam_params, frame)
            if beam.reason in ("not_found", "low_contrast"):
                # It may have moved out of the window: search the whole frame; a dim beam on a
                # burn at the hint is reported only if nothing better turns up.
                full = detect_beam(image, None, self.beam_params, frame)
                beam = full if (full.valid or beam.reason == "not_found") else beam
        else:
            beam = detect_beam(image, None, self.beam_params, frame)
        # Keep the hint while the beam is dim (on a burn) or the frame is blinded by the pulse
        # that makes the burn, so the frames after it can say "low_contrast" too.
        if beam.valid or beam.reason == "low_contrast":
            self._beam_hint[side] = beam.uv_px
        elif beam.reason != "saturated":
            self._beam_hint[side] = None
        tip = detect_tip(image, self._tip_hint[side], tip_params, frame)
        if tip.reason != "saturated":
            self._tip_hint[side] = tip if tip.valid else None
        return beam, tip

    def _tip_params(self, side: int, tool_axis: np.ndarray | None) -> TipParams:
        """The end cap's aspect for this camera, from the probe's 3D axis when it is known."""
        axis = tool_axis if tool_axis is not None else self._axis_3d
        if axis is None:
            return self.tip_params
        M = self.M_left if side == 0 else self.M_right
        if M is not None and self._tip_mm is not None:
            k = end_aspect_for_axis(axis, self._centres[side], self._tip_mm)
        else:
            k = end_aspect_for_axis(axis)
        return replace(self.tip_params, end_aspect=k)

    def process(self, left_bgr: np.ndarray, right_bgr: np.ndarray,
                tool_axis: np.ndarray | None = None) -> PairDetection:
        """Detect in both images and triangulate. tool_axis: the probe's 3D direction if known
        (e.g. R @ offset / |offset| from ASAP); otherwise the previous pair's estimate is used."""
        bl, tl = self._one(left_bgr, 0, self._tip_params(0, tool_axis))
        br, tr = self._one(right_bgr, 1, self._tip_params(1, tool_axis))
        beam_mm = tip_mm = None
        if self.M_left is not None and self.M_right is not None:
            if bl.valid and br.valid:
                beam_mm = triangulate(self.M_left, self.M_right, bl.uv_px, br.uv_px)[0]
            if tl.valid and tr.valid:
                tip_mm = triangulate(self.M_left, self.M_right, tl.uv_px, tr.uv_px)[0]
                self._tip_mm = tip_mm
                self._axis_3d = tool_axis_from_images(self.M_left, self.M_right, tl, tr)
        return PairDetection(bl, br, tl, tr, beam_mm, tip_mm)
