"""Scoring, as the paper did it (section III.A): the 2D distance between each target and its burn.

Two sources of burn positions:
- truth: the simulator's true burn centres in surface (u, v) mm (`score_truth`);
- the post-operative image: dark spots found by threshold + contours, one ellipse fitted per burn
  (`cv2.fitEllipse`), adjoining spots split by k-means (`cv2.kmeans`), burns matched to targets by
  the Hungarian method with a gate (`score_image`).

Summaries follow MATLAB's conventions, which the paper used: `std_um` is the sample standard
deviation (ddof = 1; 0 for a single burn). Errors of targets that were not burnt (or whose burn was
not found) are NaN and are left out of mean/std/max; `burnt` counts the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol.pattern import PAPER_RING_DIAMETERS_MM  # the circles drawn on the post-op image
from protocol.summary import Summary, summarize  # noqa: F401  (scoring states its results in these)


class ScoringError(ValueError):
    """Scoring inputs that do not fit (shapes, mapping); says what was expected."""

BURN_DIAMETER_UM = 250.0  # the laser spot the simulator burns (brief; paper: 200–400 µm spots)
# Spots are cut at this fraction of the burns' darkness: above half, so the cut stays clear of
# vessels (a dark vessel darkens the retina by about 0.4 in the brightest channel, a burn by ~0.8),
# low enough that the outline still follows the burn's steep edge. Any fixed fraction leaves a
# round burn's centre where it is.
_LEVEL_OF_PEAK = 0.6

# Annotation colours (BGR), as in the paper's Fig. 7/9.
RING_BGR = (0, 0, 255)
ELLIPSE_BGR = (0, 200, 0)
KMEANS_BGR = (255, 0, 0)
TARGET_BGR = (255, 0, 255)


# --- summaries and truth -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TruthScore:
    errors_um: np.ndarray  # (N,), NaN where the target was not burnt
    summary: Summary


def _targets_array(targets_uv_mm: object) -> np.ndarray:
    t = np.asarray(targets_uv_mm, dtype=float)
    if t.ndim != 2 or t.shape[1] != 2 or len(t) == 0 or not np.all(np.isfinite(t)):
        raise ScoringError(f"targets_uv_mm must be a finite (N, 2) array with N >= 1, got shape {t.shape}")
    return t


def score_truth(
    targets_uv_mm: np.ndarray | Sequence[Sequence[float]],
    burns_uv_mm_by_target: Mapping[int, object] | Sequence[object] | np.ndarray,
) -> TruthScore:
    """Errors between targets and their burns' true centres, both surface (u, v) mm.

    `burns_uv_mm_by_target` is either a mapping target index -> (u, v) (missing or None: not burnt),
    or a sequence aligned with the targets whose entries are (u, v), None, or NaN (not burnt).
    """
    t = _targets_array(targets_uv_mm)
    burns = np.full_like(t, np.nan)
    if isinstance(burns_uv_mm_by_target, Mapping):
        items = burns_uv_mm_by_target.items()
    else:
        seq = list(burns_uv_mm_by_target)
        if len(seq) != len(t):
            raise ScoringError(f"{len(seq)} burn entries for {len(t)} targets; give one per target (None if unburnt)")
        items = enumerate(seq)
    for i, b in items:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < len(t)):
            raise ScoringError(f"burn given for target {i!r}, but targets are 0..{len(t) - 1}")
        if b is None:
            continue
        arr = np.asarray(b, dtype=float).reshape(-1)
        if arr.shape != (2,):
            raise ScoringError(f"burn of target {i} must be one (u, v) pair, got shape {np.asarray(b).shape}")
        burns[i] = arr
    errors_um = np.linalg.norm(burns - t, axis=1) * 1000.0
    return TruthScore(errors_um, summarize(errors_um))


# --- the pixel <-> surface mapping ---------------------------------------------------------------


@dataclass(frozen=True)
class PixelMapping:
    """Post-operative image pixels <-> surface (u, v) mm.

    `origin_px` is the pixel `(u_px, v_px)` = (column, row) of the surface origin (the pattern
    centre); `mm_per_px` the scale. Surface u runs along image columns; surface v runs up the image
    (`v_up=True`, as seen from above with the normal toward the viewer) or down it.
    """

    mm_per_px: float
    origin_px: tuple[float, float]
    v_up: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mm_per_px) and self.mm_per_px > 0):
            raise ScoringError(f"mm_per_px must be > 0, got {self.mm_per_px}")

    @property
    def _sign(self) -> np.ndarray:
        return np.array([1.0, -1.0 if self.v_up else 1.0])

    def to_uv_mm(self, px: np.ndarray) -> np.ndarray:
        p = np.asarray(px, dtype=float).reshape(-1, 2)
        return (p - np.asarray(self.origin_px)) * self.mm_per_px * self._sign

    def to_px(self, uv_mm: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_mm, dtype=float).reshape(-1, 2)
        return uv * self._sign / self.mm_per_px + np.asarray(self.origin_px)


# --- burn detection ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Burn:
    """One burn found in the image. Pixel coordinates follow OpenCV: (column, row).

    `center_px` is the fitted ellipse's centre, or the k-means centre where no sound ellipse could
    be fitted; `ellipse` is OpenCV's rotated rectangle `((cx, cy), (w, h), angle_deg)` or None;
    `split` tells that the burn came from a dark spot that k-means split into several burns.
    """

    center_px: np.ndarray
    center_uv_mm: np.ndarray
    kmeans_px: np.ndarray
    ellipse: tuple | None
    spot: int
    split: bool


def _brightness(image_bgr: np.ndarray) -> np.ndarray:
    """The brightest channel: burns are dark in every channel, while the retina's vessels are dark
    red and keep a high red value, and white paper is bright in all three."""
    img = np.asarray(image_bgr)
    if img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ScoringError(f"post-operative image must be uint8 grey or BGR, got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img if img.ndim == 2 else img.max(axis=2))


def _smooth(value: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(value.astype(np.float32), (0, 0), 1.0)


def _disk(diameter_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter_px, diameter_px))


def _spots(darkness: np.ndarray, level: float, burn_px: float) -> tuple[int, np.ndarray, np.ndarray]:
    """Connected dark spots at `level`, after an opening by a disk of 0.6 burn diameters. An opening
    keeps every union of disks larger than its own (lone burns, touching pairs: the outline of each
    burn is untouched) and removes whatever is thinner (vessels up to ~150 µm wide, fibres, specks,
    the stretch of a vessel that runs into a burn)."""
    mask = (darkness > level).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disk(max(3, int(0.6 * burn_px) | 1)))
    n, labels, stats = cv2.connectedComponentsWithStats(mask, connectivity=8)[:3]
    return n, labels, stats


def _component(labels: np.ndarray, stats: np.ndarray, i: int) -> tuple[slice, slice, np.ndarray]:
    """Spot i's bounding box (row and column slices) and its mask within that box."""
    x, y, w, h = (int(v) for v in stats[i, :4])
    rows, cols = slice(y, y + h), slice(x, x + w)
    return rows, cols, labels[rows, cols] == i


def _burn_like(labels: np.ndarray, stats: np.ndarray, i: int, dist: np.ndarray, ref_area: float) -> bool:
    """Spot i is big enough (0.3 of a burn) and thick enough (its distance-transform peak reaches
    0.65 of a burn's radius) to be a burn, not a speck or a piece of vessel."""
    if stats[i, cv2.CC_STAT_AREA] < 0.3 * ref_area:
        return False
    rows, cols, sub = _component(labels, stats, i)
    return float(dist[rows, cols][sub].max()) >= 0.65 * math.sqrt(ref_area / math.pi)


def _kmeans_centres(points: np.ndarray, k: int) -> np.ndarray:
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)
    cv2.setRNGSeed(0)  # k-means++ seeding draws from OpenCV's RNG: fix it so a score is repeatable
    _, _, centres = cv2.kmeans(points.astype(np.float32), k, None, criteria, 5, cv2.KMEANS_PP_CENTERS)
    return centres.astype(float)


def _fit_robust(points: np.ndarray) -> tuple | None:
    """`cv2.fitEllipse`, refitted twice without outline points far off the ellipse (where a vessel
    or a fibre meets the burn, the outline runs a little way along it and would pull the centre)."""
    pts = points.reshape(-1, 2).astype(np.float32)
    if len(pts) < 5:
        return None
    ell = cv2.fitEllipse(pts)
    for _ in range(2):
        (cx, cy), (w, h), ang = ell
        if min(w, h) <= 0:
            return None
        c, s = math.cos(math.radians(ang)), math.sin(math.radians(ang))
        dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
        x, y = c * dx + s * dy, -s * dx + c * dy
        rho = np.sqrt((x / (w / 2)) ** 2 + (y / (h / 2)) ** 2)
        resid = (rho - 1.0) * (w + h) / 4  # ≈ px off the outline
        mad = float(np.median(np.abs(resid - np.median(resid))))
        keep = np.abs(resid) <= max(1.0, 2.5 * 1.4826 * mad)
        if keep.all() or keep.sum() < max(5, 0.6 * len(pts)):
            break
        ell = cv2.fitEllipse(pts[keep])
        pts = pts[keep]
    return ell


def _fit_split(contour: np.ndarray, centres: np.ndarray, r_px: float) -> list[tuple | None]:
    """One ellipse per k-means cluster, fitted to the part of the spot's outline that belongs to that
    burn alone: outline points nearest its centre, minus those near another burn (the junction,
    where two burns' soft edges add and bulge the outline). Two rounds: k-means centres, then the
    first ellipses' centres, pick the points."""
    pts = contour.reshape(-1, 2).astype(float)
    est = centres.copy()
    fits: list[tuple | None] = [None] * len(centres)
    for _ in range(2):
        d = np.linalg.norm(pts[:, None, :] - est[None, :, :], axis=2)
        owner = np.argmin(d, axis=1)
        for j in range(len(est)):
            others = np.delete(d, j, axis=1)
            keep = (owner == j) & (others.min(axis=1) > 1.2 * r_px)
            sel = pts[keep]
            if len(sel) < 8:
                fits[j] = None
                continue
            ang = np.sort(np.arctan2(sel[:, 1] - est[j, 1], sel[:, 0] - est[j, 0]))
            widest_gap = np.max(np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]])))
            # An arc of less than half a turn does not pin the centre down: keep the k-means centre.
            fits[j] = _fit_robust(sel) if widest_gap < np.pi else None
        est = np.array([f[0] if f is not None else c for f, c in zip(fits, centres)], dtype=float)
    return fits


def _sound(ellipse: tuple | None, near_px: np.ndarray, r_px: float) -> bool:
    """An ellipse is kept if it is about one burn's size and sits where k-means put that burn."""
    if ellipse is None:
        return False
    (cx, cy), (w, h), _ = ellipse
    size_ok = 0.5 * 2 * r_px <= min(w, h) and max(w, h) <= 2.0 * 2 * r_px
    return bool(size_ok and math.hypot(cx - near_px[0], cy - near_px[1]) < r_px)


def detect_burns(
    image_bgr: np.ndarray,
    mapping: PixelMapping,
    *,
    burn_diameter_um: float = BURN_DIAMETER_UM,
    candidate_level: float = 0.2,
) -> list[Burn]:
    """Find the burns in a post-operative image (burns only: no tool, no aiming beam).

    1. darkness = 1 - brightness / background, with a first background from a median over ~3 burn
       diameters (burns are a minority there, so it follows vignetting and tissue colour);
    2. the burns' darkness is the median of the candidate spots' peaks (every burn got the same
       pulse); spots are cut at 0.6 of it (`_LEVEL_OF_PEAK`), and those too small or too thin to be
       a burn are dropped (`_burn_like`);
    3. the background is then redone without the burns: the image under (dilated) burns is inpainted
       from their surroundings (`cv2.inpaint`), so a vessel running under a burn stays in the
       background instead of widening the burn on its side, and everything outside burns has zero
       darkness. Spots are cut again on that darkness;
    4. a spot of k times a single burn's area (the median area of single-sized spots) is split into
       k by k-means on its pixels, and one ellipse per burn is fitted (`_fit_split`); a lone burn
       gets one ellipse on its whole outline (`_fit_robust`).
    """
    burn_px = burn_diameter_um / 1000.0 / mapping.mm_per_px
    if burn_px < 4:
        raise ScoringError(f"a {burn_diameter_um} µm burn is only {burn_px:.1f} px across; need a finer image (>= 4 px)")
    value = _brightness(image_bgr)
    smooth = _smooth(value)
    median_bg = cv2.medianBlur(value, max(int(3 * burn_px) | 1, 5)).astype(np.float32)
    dark = 1.0 - smooth / np.maximum(median_bg, 1.0)
    nominal_area = math.pi * (burn_px / 2) ** 2

    n, labels, stats = _spots(dark, candidate_level, burn_px)
    peaks = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] >= 0.3 * nominal_area:
            rows, cols, sub = _component(labels, stats, i)
            peaks.append(float(np.percentile(dark[rows, cols][sub], 95)))
    if not peaks:
        return []
    burn_dark = float(np.median(peaks))
    level = max(candidate_level, _LEVEL_OF_PEAK * burn_dark)

    n, labels, stats = _spots(dark, level, burn_px)
    dist = cv2.distanceTransform((labels > 0).astype(np.uint8), cv2.DIST_L2, 5)
    kept = [i for i in range(1, n) if _burn_like(labels, stats, i, dist, nominal_area)]
    if not kept:
        return []
    # Holes reach a quarter diameter past the cut outlines, enough for soft edges of ~20 µm; on
    # synthetic retinas larger holes continued the vessels worse, smaller ones left edges outside.
    holes = cv2.dilate(np.isin(labels, kept).astype(np.uint8), _disk(int(0.5 * burn_px) | 1))
    background = _smooth(cv2.inpaint(value, holes, 3, cv2.INPAINT_NS))
    dark = 1.0 - smooth / np.maximum(background, 1.0)

    n, labels, stats = _spots(dark, level, burn_px)
    dist = cv2.distanceTransform((labels > 0).astype(np.uint8), cv2.DIST_L2, 5)
    areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
    single = areas[(areas > 0.4 * nominal_area) & (areas < 1.6 * nominal_area)]
    ref_area = float(np.median(single)) if single.size else nominal_area
    r_ref = math.sqrt(ref_area / math.pi)

    burns: list[Burn] = []
    for i in range(1, n):
        if not _burn_like(labels, stats, i, dist, ref_area):
            continue
        rows, cols, sub = _component(labels, stats, i)
        r_idx, c_idx = np.nonzero(sub)
        pixels = np.column_stack([c_idx + cols.start, r_idx + rows.start]).astype(float)
        k = min(max(1, int(round(stats[i, cv2.CC_STAT_AREA] / ref_area))), len(pixels))
        centres = _kmeans_centres(pixels, k)
        contours, _ = cv2.findContours(sub.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        contour = max(contours, key=len) + np.array([cols.start, rows.start])
        fits = [_fit_robust(contour)] if k == 1 else _fit_split(contour, centres, r_ref)
        for j in range(k):
            ell = fits[j] if _sound(fits[j], centres[j], r_ref) else None
            c = np.array(ell[0], dtype=float) if ell is not None else centres[j]
            burns.append(Burn(c, mapping.to_uv_mm(c)[0], centres[j], ell, i - 1, k > 1))
    return burns


# --- matching and the image score ----------------------------------------------------------------


def default_gate_um(targets_uv_mm: np.ndarray) -> float:
    """Half the smallest target spacing (a burn nearer another target is ambiguous); 300 µm for one."""
    t = _targets_array(targets_uv_mm)
    if len(t) < 2:
        return 300.0
    d = np.linalg.norm(t[:, None] - t[None, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(d.min()) * 1000.0 / 2.0


def match_burns(
    targets_uv_mm: np.ndarray, burns_uv_mm: np.ndarray, gate_um: float
) -> tuple[np.ndarray, np.ndarray]:
    """Assign burns to targets (Hungarian, minimum total distance); pairs farther than `gate_um` are
    not matched. Returns (burn index per target or -1, error µm per target or NaN)."""
    t = _targets_array(targets_uv_mm)
    b = np.asarray(burns_uv_mm, dtype=float).reshape(-1, 2)
    burn_of = np.full(len(t), -1)
    err = np.full(len(t), np.nan)
    if len(b) == 0:
        return burn_of, err
    d_um = np.linalg.norm(t[:, None] - b[None, :], axis=2) * 1000.0
    # Out-of-gate pairs get a cost no in-gate assignment can beat, then are dropped.
    cost = np.where(d_um <= gate_um, d_um, 1e9)
    rows, cols = linear_sum_assignment(cost)
    for r, c in zip(rows, cols):
        if d_um[r, c] <= gate_um:
            burn_of[r] = c
            err[r] = d_um[r, c]
    return burn_of, err


@dataclass(frozen=True, eq=False)
class ImageScore:
    burns: tuple[Burn, ...]
    burn_of_target: np.ndarray  # (N,) index into `burns`, -1 if no burn was matched
    errors_um: np.ndarray  # (N,), NaN where unmatched
    summary: Summary
    unmatched_burns: tuple[int, ...]  # burns matched to no target (stray or out of the gate)
    annotated_bgr: np.ndarray


def annotate(
    image_bgr: np.ndarray,
    mapping: PixelMapping,
    targets_uv_mm: np.ndarray,
    burns: Sequence[Burn],
    ring_diameters_mm: Sequence[float] = PAPER_RING_DIAMETERS_MM,
) -> np.ndarray:
    """The paper's Fig. 7/9 overlay: pattern circles (red), fitted ellipses (green), k-means centres
    (blue dots), targets (small magenta crosses)."""
    img = np.asarray(image_bgr)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    centre = mapping.to_px(np.zeros(2))[0]
    c16 = tuple(int(round(v * 16)) for v in centre)
    for d in ring_diameters_mm:
        r16 = int(round(d / 2 / mapping.mm_per_px * 16))
        cv2.circle(out, c16, r16, RING_BGR, 1, cv2.LINE_AA, shift)
    for b in burns:
        if b.ellipse is not None:
            cv2.ellipse(out, b.ellipse, ELLIPSE_BGR, 1, cv2.LINE_AA)
        k16 = tuple(int(round(v * 16)) for v in b.kmeans_px)
        cv2.circle(out, k16, 2 * 16, KMEANS_BGR, -1, cv2.LINE_AA, shift)
    for p in mapping.to_px(targets_uv_mm):
        cv2.drawMarker(out, (int(round(p[0])), int(round(p[1]))), TARGET_BGR, cv2.MARKER_CROSS, 7, 1)
    return out


def score_image(
    image_bgr: np.ndarray,
    targets_uv_mm: np.ndarray | Sequence[Sequence[float]],
    mapping: PixelMapping,
    *,
    burn_diameter_um: float = BURN_DIAMETER_UM,
    gate_um: float | None = None,
    ring_diameters_mm: Sequence[float] = PAPER_RING_DIAMETERS_MM,
    annotate_path: str | Path | None = None,
) -> ImageScore:
    """Score from the post-operative image: detect burns, match them to the targets (gate: half the
    smallest target spacing unless given), summarise, and draw (and save, if asked) the overlay."""
    t = _targets_array(targets_uv_mm)
    burns = detect_burns(image_bgr, mapping, burn_diameter_um=burn_diameter_um)
    gate = default_gate_um(t) if gate_um is None else float(gate_um)
    uv = np.array([b.center_uv_mm for b in burns]).reshape(-1, 2)
    burn_of, err = match_burns(t, uv, gate)
    used = set(int(i) for i in burn_of if i >= 0)
    unmatched = tuple(i for i in range(len(burns)) if i not in used)
    overlay = annotate(image_bgr, mapping, t, burns, ring_diameters_mm)
    if annotate_path is not None:
        path = Path(annotate_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), overlay):
            raise ScoringError(f"could not write the annotated image to {path} (extension .png or .jpg?)")
    return ImageScore(tuple(burns), burn_of, err, summarize(err), unmatched, overlay)
