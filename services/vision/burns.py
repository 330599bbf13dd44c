"""Burns found in the live images after their pulse: where each shot really burnt, as the cameras see it.

The treatment beam does not run exactly along the aiming beam (a real laser's two beams are aligned to
within tens of µm, and the software is told nothing of it), so every burn lands that far beside the
spot vision servoed on. Only the burns show it. After a laser event, the first frame pair in which the
aiming beam has moved off the shot's spot is searched near where the beam was at the last valid frame
before the pulse: a dark, compact spot in each image, its centroid triangulated. The controller learns
the offset from them (services/controller/core.py, `learn_burn_offset`).

Pure: images, pixels and stamps in, pixels out (the node feeds it; tests render a world).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

SEARCH_HALF_PX = 40        # the window's half-size: a 250 um burn is ~25 px, the beam moves ~10 px in a frame
CLEAR_PX = 30              # the aiming beam must be this far off the spot before the spot is looked at
SETTLE_NS = 30_000_000     # after the pulse's end: the flash's frame and a smeared one are not searched
GIVE_UP_NS = 600_000_000   # a burn not seen this long after its pulse is given up (counted)
DARK_FRACTION = 0.5        # a burn pixel is darker than this fraction of the window's median (paper, retina)
MIN_AREA_PX = 30           # ~6 px across: smaller is texture or noise
MAX_AREA_PX = 3000         # ~60 px across: larger is the probe's shaft or a vessel
MIN_FILL = 0.45            # area over its enclosing circle's: rejects the shaft and vessels (elongated)
KNOWN_PX = 8.0             # a spot this close to an earlier burn is that burn, not this shot's
MAX_OFF_PX = 25            # how far from the beam's last seen spot a burn may be: the pulse's ~100 um of motion
                           # and the beams' offset; further is a neighbour's burn or a vessel


def find_burn_px(grey: np.ndarray, centre_px, known_px=(), half_px: int = SEARCH_HALF_PX) -> tuple[np.ndarray | None, str]:
    """The centroid (u, v) of the burn-like dark spot nearest `centre_px` in a grey image, ignoring
    spots at `known_px` (earlier burns), or (None, why not)."""
    h, w = grey.shape[:2]
    cu, cv_ = (int(round(float(c))) for c in centre_px)
    u0, u1 = max(cu - half_px, 0), min(cu + half_px + 1, w)
    v0, v1 = max(cv_ - half_px, 0), min(cv_ + half_px + 1, h)
    if u1 - u0 < half_px or v1 - v0 < half_px:
        return None, "the shot's spot is at the image's edge"
    crop = cv2.GaussianBlur(np.ascontiguousarray(grey[v0:v1, u0:u1]), (3, 3), 0).astype(np.float32)
    background = float(np.median(crop))
    if background <= 0:
        return None, "no surface to see a burn on"
    mask = (crop < DARK_FRACTION * background).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    known = np.asarray(known_px, float).reshape(-1, 2)
    best, best_d = None, np.inf
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if not MIN_AREA_PX <= area <= MAX_AREA_PX:
            continue
        sel = labels == i
        pts = np.column_stack(np.nonzero(sel)[::-1]).astype(np.float32)
        (_, _), r = cv2.minEnclosingCircle(pts)
        if area < MIN_FILL * np.pi * max(r, 1.0) ** 2:
            continue
        # the centroid weighted by darkness: the smeared burn's centre is its path's mean
        wgt = np.clip(background - crop[sel], 0, None)
        c = (pts * wgt[:, None]).sum(axis=0) / max(float(wgt.sum()), 1e-9) + [u0, v0]
        if len(known) and np.min(np.linalg.norm(known - c, axis=1)) < KNOWN_PX:
            continue
        d = float(np.linalg.norm(c - [cu, cv_]))
        if d <= MAX_OFF_PX and d < best_d:
            best, best_d = c, d
    if best is None:
        return None, "no burn-like spot near the shot"
    return best.astype(float), "ok"


@dataclass
class Shot:
    target_id: int
    burn_id: int
    stamp_ns: int
    end_ns: int
    left_px: np.ndarray          # the aiming beam at the last valid frame before the pulse
    right_px: np.ndarray


@dataclass
class BurnWatch:
    """Shots waiting to be seen, and the burns already seen (so a neighbour is not taken for a new one)."""
    pending: list[Shot] = field(default_factory=list)
    seen_left: list[np.ndarray] = field(default_factory=list)
    seen_right: list[np.ndarray] = field(default_factory=list)
    given_up: int = 0

    def shot(self, target_id: int, burn_id: int, stamp_ns: int, pulse_ns: int, left_px, right_px) -> None:
        self.pending.append(Shot(int(target_id), int(burn_id), int(stamp_ns), int(stamp_ns) + int(pulse_ns),
                                 np.asarray(left_px, float), np.asarray(right_px, float)))

    def clear(self) -> None:
        self.pending.clear()
        self.seen_left.clear()
        self.seen_right.clear()

    def look(self, stamp_ns: int, grey_left: np.ndarray, grey_right: np.ndarray,
             beam_left_px=None, beam_right_px=None) -> list[tuple[Shot, np.ndarray, np.ndarray]]:
        """Shots whose burn this frame pair shows: [(shot, left_px, right_px)]. A shot is looked at in
        the first frame after its pulse (and SETTLE_NS) where the aiming beam is CLEAR_PX off its spot in
        both images, or not found in them; a shot still unseen GIVE_UP_NS after its pulse is dropped."""
        found, keep = [], []
        for s in self.pending:
            if stamp_ns < s.end_ns + SETTLE_NS:
                keep.append(s)
                continue
            if stamp_ns > s.end_ns + GIVE_UP_NS:
                self.given_up += 1
                continue
            near = any(b is not None and np.linalg.norm(np.asarray(b, float) - c) < CLEAR_PX
                       for b, c in ((beam_left_px, s.left_px), (beam_right_px, s.right_px)))
            if near:
                keep.append(s)
                continue
            pl, _ = find_burn_px(grey_left, s.left_px, self.seen_left)
            pr, _ = find_burn_px(grey_right, s.right_px, self.seen_right)
            if pl is None or pr is None:
                keep.append(s)      # occluded in one view, perhaps: the next frame may show it
                continue
            self.seen_left.append(pl)
            self.seen_right.append(pr)
            found.append((s, pl, pr))
        self.pending = keep
        return found
