"""The red aiming beam in one image (paper II.B, II.D): a coarse search on the 4x-downsampled
frame, then a sub-pixel refinement at full resolution in a small window.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from services.vision.coarse import DOWNSAMPLE, CoarseFrame, _coarse_to_full, _median, _redness

BEAM_REASONS = ("ok", "not_found", "saturated", "low_contrast", "ambiguous")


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
    occluded_full_share: float = 0.05 # dark grey hiding this share of the spot's 2-sigma disc (or
                                      # more) hands its centre fully to the fixed-sigma fit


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

    hint_px (u, v): search only within hint_radius_px of it (the previous valid detection; the
    pipeline searches the whole frame on the next pair when that fails); if nothing is found there
    and the surface at the hint has turned dark, the beam is on the burn it just made: low_contrast. frame:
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
    would otherwise pull away. That fit has a free sigma and is kept only behind gates (its shift,
    its sigma), which suits a vessel's dimming. A dark grey occluder (a fresh burn, the tool) can
    hide half the spot; there the free fit is ill-conditioned and its gates flip under a DN of
    noise, so the centre moves, in proportion to the share hidden, to a fit with the spot's sigma
    fixed (three linear unknowns), held to one sigma: no switch.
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
        occluder_dark = (hi < P.occluder_fraction * bright) & (cv2.subtract(hi, lo) <= P.occluder_max_chroma)
        occluder = occluder_dark.copy()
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
    rr = np.hypot(uu - u, vv - v)
    disc = rr < 2.0 * sig
    if not (disc & occluder).any():
        return float(u), float(v), contrast, area
    sel = core & (rr < 2.5 * sig) & (excess > 0.2 * contrast)
    cu, cv = u, v
    fit = _gauss_centre(uu, vv, excess, sel, u, v)
    if fit is not None:
        fu, fv, fsig = fit
        if np.hypot(fu - u, fv - v) < sig and 0.5 * sig < fsig < 2.0 * sig:
            cu, cv = fu, fv
    dark = disc & occluder_dark
    if dark.any():
        fixed = _gauss_centre(uu, vv, excess, sel, u, v, sigma_px=sig)
        if fixed is not None:
            du, dv = fixed[0] - u, fixed[1] - v
            step = float(np.hypot(du, dv))
            if step > sig:
                du, dv = du * sig / step, dv * sig / step
            k = min(1.0, float(np.count_nonzero(dark)) / (P.occluded_full_share * float(np.count_nonzero(disc))))
            cu, cv = (1.0 - k) * cu + k * (u + du), (1.0 - k) * cv + k * (v + dv)
    return float(cu), float(cv), contrast, area


def _gauss_centre(uu, vv, excess, sel, u, v, sigma_px: float | None = None):
    """Centre and sigma of an isotropic Gaussian fitted to excess[sel] (Guo 2011: ln y is a
    parabola, least squares weighted by y^2). With sigma_px given, its curvature is fixed: three
    linear unknowns (height and centre), well conditioned on a spot half hidden. None if there are
    too few pixels or the fit is degenerate."""
    y = excess[sel].astype(np.float64)
    if y.size < 8:
        return None
    x1 = uu[sel] - u
    x2 = vv[sel] - v
    if sigma_px is not None:
        s2 = float(sigma_px) ** 2
        A = np.column_stack([np.ones_like(y), x1, x2]) * y[:, None]
        coef, *_ = np.linalg.lstsq(A, (np.log(y) + (x1 * x1 + x2 * x2) / (2.0 * s2)) * y, rcond=None)
        return u + coef[1] * s2, v + coef[2] * s2, float(sigma_px)
    A = np.column_stack([np.ones_like(y), x1, x2, x1 * x1 + x2 * x2]) * y[:, None]
    coef, *_ = np.linalg.lstsq(A, np.log(y) * y, rcond=None)
    d = coef[3]
    if not d < 0:
        return None
    return u - coef[1] / (2 * d), v - coef[2] / (2 * d), float(np.sqrt(-1.0 / (2 * d)))
