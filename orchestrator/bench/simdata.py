"""Frames and calibration scans rendered by hardware_sim, for the vision tests and the benchmark.

Drives the simulated Micron through tip goals and tilted probe axes (by moving the RCM goal, which
the 6-DOF platform follows) and collects, at camera triggers, the two images, the ASAP platform
pose and the ground truth. Imports hardware_sim only when called; the vision core never does.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.rig import NOMINAL_TIP_OFFSET_MM

NOMINAL_OFFSET_MM = np.array(NOMINAL_TIP_OFFSET_MM)


@dataclass
class SimSample:
    left: np.ndarray             # bgr8
    right: np.ndarray
    p_mm: np.ndarray             # ASAP platform position at the trigger
    R: np.ndarray                # ASAP platform rotation
    truth: object                # hardware_sim.world.Truth


def settle(w, settle_ticks: int):
    """Step the world until a frame is due after at least `settle_ticks` ticks; that tick's output."""
    ticks = 0
    while True:
        out = w.step()
        ticks += 1
        if out.frame_due and ticks >= settle_ticks:
            return out


def _tilted(d0: np.ndarray, ax_deg: float, ay_deg: float) -> np.ndarray:
    """d0 tilted about two axes perpendicular to it (and to each other)."""
    e1 = np.cross(d0, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d0, e1)
    rot = Rotation.from_rotvec(np.deg2rad(ax_deg) * e1) * Rotation.from_rotvec(np.deg2rad(ay_deg) * e2)
    return rot.apply(d0)


def scan(n: int, seed: int = 0, scenario: str = "clamped", tilt_deg: float = 10.0,
         area_mm: float = 3.0, along_mm: tuple[float, float] = (1.2, 4.5), settle_ticks: int = 60,
         world=None, path: str = "random", sweep_period: int = 600):
    """Yield n SimSamples: tip goals over an area_mm square around the aim point, along_mm above
    the surface along the probe, with the probe tilted uniformly +-tilt_deg about two axes
    (the workspace cylinder reaches 2 mm either side of the neutral tip, 3 mm up the probe).
    path "random": independent poses (a calibration data set); "sweep": a smooth Lissajous path
    through the same ranges, repeating every sweep_period samples (600: about 0.05 mm per frame,
    the pace of a live scan), so consecutive frames differ a little.
    """
    from hardware_sim.world import World  # lazy: only tests and the bench use the simulator

    rng = np.random.default_rng(seed)
    w = world if world is not None else World.from_scenario(scenario, seed=seed)
    w.set_enabled(True)
    A, d0 = w.aim_point_mm, w.neutral_beam_dir
    rcm_dist = float(np.linalg.norm(w.neutral_tip_mm - w.rcm_mm))
    if path not in ("random", "sweep"):
        raise ValueError(f"path must be 'random' or 'sweep', got {path!r}")
    for i in range(n):
        if path == "random":
            d = _tilted(d0, *rng.uniform(-tilt_deg, tilt_deg, 2))
            xy = rng.uniform(-area_mm / 2, area_mm / 2, 2)
            along = rng.uniform(*along_mm)
        else:
            ph = 2 * np.pi * i / sweep_period
            d = _tilted(d0, tilt_deg * np.sin(1.3 * ph), tilt_deg * np.cos(0.7 * ph))
            xy = area_mm / 2 * np.array([np.sin(3 * ph), np.sin(2 * ph + np.pi / 4)])
            along = np.mean(along_mm) + 0.5 * (along_mm[1] - along_mm[0]) * np.sin(ph)
        tip = A + np.array([xy[0], xy[1], 0.0]) - along * d
        w.set_goal(tip, tip - rcm_dist * d, NOMINAL_OFFSET_MM)
        out = settle(w, settle_ticks)
        left, right = w.render_pair()
        q = out.asap.platform_q_xyzw
        yield SimSample(left, right, np.array(out.asap.platform_p_mm), Rotation.from_quat(q).as_matrix(), w.truth())
