"""Where the treatment beam burns beside the aiming beam, learnt from the burns vision sees.

A laser's treatment and aiming beams are aligned to tens of µm, and nothing but the burns shows by how
much: every burn lands that far beside the spot the servo put the aiming beam on. Vision finds each burn
in the frames after its pulse (services/vision/burns.py, VisionResult.burns); its in-plane distance
from the beam estimate averaged over that pulse is one sample of the offset. The controller aims the
aiming beam that much short of each target (core.py, config `learn_burn_offset`).
"""
from __future__ import annotations

from collections import deque

import numpy as np


class BurnOffset:
    """The pulses still to be matched with their burns, and the offsets the burns showed."""

    def __init__(self, max_mm: float, history_ticks: int = 1000) -> None:
        self.max_mm = float(max_mm)
        self.pulses: dict[int, tuple[int, int]] = {}   # target id -> (start_ns, end_ns) of its pulse
        # the beam estimate of every recent pose tick: a pulse's mean is taken from it by stamps when its
        # burn is seen, so when the laser event reached the controller does not matter (one seed, one result)
        self.history: deque = deque(maxlen=history_ticks)
        self.offsets: list[np.ndarray] = []      # in-plane burn - beam, one per burn taken
        self.rejected = 0

    def pulse(self, target_id: int, start_ns: int, end_ns: int) -> None:
        self.pulses[int(target_id)] = (int(start_ns), int(end_ns))

    def on_estimate(self, stamp_ns: int, est_mm: np.ndarray) -> None:
        self.history.append((int(stamp_ns), np.asarray(est_mm, dtype=float)))

    def on_burn_seen(self, target_id: int, burn_mm, plane) -> bool:
        """The burn of `target_id` as vision triangulated it; True if it was taken as a sample (the burn's
        centre is the beam's mean over its pulse)."""
        burn = np.asarray(burn_mm, dtype=float).reshape(-1)
        if burn.shape != (3,) or not np.all(np.isfinite(burn)):   # checked first: a bad burn costs no pulse
            raise ValueError(f"on_burn_seen: burn_mm must be 3 finite numbers, got {burn_mm!r}")
        window = self.pulses.pop(int(target_id), None)
        if window is None or plane is None:
            return False
        during = [e for t, e in self.history if window[0] <= t <= window[1]]
        if not during:
            return False
        d = plane.in_plane(burn - np.mean(during, axis=0))
        if np.linalg.norm(d) > self.max_mm:
            self.rejected += 1     # not this shot's burn (a neighbour, a vessel), or a bad triangulation
            return False
        self.offsets.append(d)
        return True

    @property
    def offset_mm(self) -> np.ndarray:
        """The offset learnt so far (in-plane; zeros before any burn): the burns' mean, shrunk toward
        zero as if one more burn had shown none, so the first burn's noise is not taken whole."""
        if not self.offsets:
            return np.zeros(3)
        return np.sum(self.offsets, axis=0) / (len(self.offsets) + 1)
