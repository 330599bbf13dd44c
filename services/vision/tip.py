"""The tool tip in one image (paper II.C.1): the far end of the dark grey shaft, found on the
4x-downsampled frame and refined at full resolution in a strip along the shaft; the end cap's
aspect from the probe's 3D axis.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from services.vision.coarse import DOWNSAMPLE, CoarseFrame, _coarse_to_full, _median

TIP_REASONS = ("ok", "not_found", "saturated", "cut_by_border")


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
        if not (0.5 <= square_end[0] <= w_img - 1.5 and 0.5 <= square_end[1] <= h_img - 1.5):
            # the shaft's mass runs into the image's edge: what ends there is the view, not the tool
            # (a tip out of view was reported ~10 px inside the edge, the end cap's length, up to
            # 900 px from the true tip on the realistic rig's calibration scan)
            return _no_tip("cut_by_border")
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

