"""Synthetic rig, calibration data and camera frames for tests and the benchmark (no simulator).

Geometry (assumption, close to what hardware_sim uses): two 800x600 pinhole cameras about 200 mm
above the surface z = 0, a 23 mm stereo base converging on the origin, focal 16,700 px (about 12 um
per pixel on the surface); the tool about 25 degrees from vertical with the platform 54 mm up the
tool from the tip; true offset about (-0.694, 0.115, 54.153) mm (the paper's figures). Frames:
paper or retina, burns, the aiming beam and the shaft, at hardware_sim's levels (render_scene).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from protocol.rig import NOMINAL_L0_MM

from services.vision.calibrate import tip_positions_mm
from services.geometry.camera import look_at_camera, project

TRUE_OFFSET_MM = np.array([-0.694, 0.115, 54.153])
FOCAL_PX = 16700.0
HEIGHT_MM = 200.0
BASE_MM = 23.0
TOOL_TILT_DEG = 25.0


def stereo_rig(focal_px: float = FOCAL_PX, height_mm: float = HEIGHT_MM,
               base_mm: float = BASE_MM) -> tuple[np.ndarray, np.ndarray]:
    """(M_left, M_right) of the assumed microscope, both looking at the origin."""
    target = np.zeros(3)
    M_l = look_at_camera([-base_mm / 2, 0.0, height_mm], target, focal_px)
    M_r = look_at_camera([base_mm / 2, 0.0, height_mm], target, focal_px)
    return M_l, M_r


def neutral_rotation(tilt_deg: float = TOOL_TILT_DEG) -> np.ndarray:
    """Platform rotation whose +z (toward the tip) points down, tilted tilt_deg from vertical.

    The tool leans toward -x at the tip, so it enters the image from the +x (right) border.
    """
    return (Rotation.from_euler("y", -tilt_deg, degrees=True)
            * Rotation.from_euler("x", 180.0, degrees=True)).as_matrix()


@dataclass
class CalibrationData:
    p_mm: np.ndarray          # (N, 3) measured platform positions
    R: np.ndarray             # (N, 3, 3) measured platform rotations
    tip_left_px: np.ndarray   # (N, 2) detections
    tip_right_px: np.ndarray  # (N, 2)
    tip_true_mm: np.ndarray   # (N, 3)
    M_left: np.ndarray        # truth
    M_right: np.ndarray
    offset_true_mm: np.ndarray


def calibration_data(seed: int, n: int = 300, detect_noise_px: float = 0.5,
                     asap_noise_mm: float = 0.005, tilt_range_deg: float = 10.0,
                     area_mm: float = 3.0, height_range_mm: float = 3.0,
                     offset_true_mm: np.ndarray = TRUE_OFFSET_MM,
                     outlier_fraction: float = 0.0, pivot_about_rcm_mm: float | None = None,
                     tilt_axes: str = "tool", roll_range_deg: float = 0.0) -> CalibrationData:
    """Scan the tip over an area_mm square, 0..height_range_mm above z = 0, tilting the tool.

    Tilts are uniform in +-tilt_range_deg about two axes, independent of the tip position:
    tilt_axes "tool" tilts about the platform's own x and y (perpendicular to the tool, which leans
    25 degrees), "world" about world x and y; roll_range_deg adds a roll about the tool's axis.
    Unless pivot_about_rcm_mm is set: then the tool pivots about a fixed RCM that far up the tool
    (the degenerate case where the offset becomes unobservable). ASAP noise: asap_noise_mm on the
    position and asap_noise_mm / 54 mm on the rotation (the same motion at the tip).
    """
    rng = np.random.default_rng(seed)
    M_l, M_r = stereo_rig()
    R0 = neutral_rotation()
    tips = np.column_stack([rng.uniform(-area_mm / 2, area_mm / 2, n),
                            rng.uniform(-area_mm / 2, area_mm / 2, n),
                            rng.uniform(0.0, height_range_mm, n)])
    if pivot_about_rcm_mm is None:
        ang = np.column_stack([rng.uniform(-tilt_range_deg, tilt_range_deg, (n, 2)),
                               rng.uniform(-roll_range_deg, roll_range_deg, n)])
        if tilt_axes == "tool":
            R_true = (Rotation.from_matrix(R0) * Rotation.from_euler("xyz", ang, degrees=True)).as_matrix()
        elif tilt_axes == "world":
            roll = Rotation.from_euler("z", ang[:, 2], degrees=True)
            R_true = (Rotation.from_euler("xy", ang[:, :2], degrees=True) * Rotation.from_matrix(R0)
                      * roll).as_matrix()
        else:
            raise ValueError(f"tilt_axes must be 'tool' or 'world', got {tilt_axes!r}")
    else:
        # Every tool axis passes through one RCM above the neutral tip.
        d0 = R0 @ offset_true_mm / np.linalg.norm(offset_true_mm)
        rcm = -pivot_about_rcm_mm * d0
        R_true = np.empty((n, 3, 3))
        for i in range(n):
            d = tips[i] - rcm
            d /= np.linalg.norm(d)
            align = Rotation.align_vectors([d], [d0])[0]
            R_true[i] = (align * Rotation.from_matrix(R0)).as_matrix()
    p_true = tips - np.einsum("nij,j->ni", R_true, offset_true_mm)
    p_meas = p_true + rng.normal(0.0, asap_noise_mm, (n, 3))
    rot_noise = Rotation.from_rotvec(rng.normal(0.0, asap_noise_mm / NOMINAL_L0_MM, (n, 3)))
    R_meas = (rot_noise * Rotation.from_matrix(R_true)).as_matrix()
    xl = project(M_l, tips) + rng.normal(0.0, detect_noise_px, (n, 2))
    xr = project(M_r, tips) + rng.normal(0.0, detect_noise_px, (n, 2))
    if outlier_fraction > 0:
        k = int(round(outlier_fraction * n))
        idx = rng.choice(n, k, replace=False)
        # A failed detection lands anywhere in the frame, in one image.
        which = rng.integers(0, 2, k)
        bad = rng.uniform([0, 0], [800, 600], (k, 2))
        xl[idx[which == 0]] = bad[which == 0]
        xr[idx[which == 1]] = bad[which == 1]
    assert np.allclose(tip_positions_mm(p_true, R_true, offset_true_mm), tips)
    return CalibrationData(p_meas, R_meas, xl, xr, tips, M_l, M_r, np.asarray(offset_true_mm, float))


# ---------------------------------------------------------------- images

WIDTH_PX, HEIGHT_PX = 800, 600
# Levels as hardware_sim renders them (configs/scenarios/base.yaml: albedo x exposure gain 0.8).
PAPER_BGR = (163.0, 169.0, 173.0)      # near-white paper
RETINA_BGR = (27.0, 61.0, 159.0)       # orange-red fundus
VESSEL_BGR = (14.0, 20.0, 86.0)        # darker red vessels
TOOL_BGR = (33.0, 33.0, 35.0)          # dark grey shaft
BEAM_GAIN_BGR = (0.054, 0.158, 0.45)   # light the beam adds at its peak, relative to the surface
BURN_ALBEDO = 0.1                      # a burn keeps a tenth of the light


def _smooth_noise(rng, shape, cell_px, amp):
    """Band-limited texture: coarse random field upsampled (paper fibre clouds, fundus mottling)."""
    h, w = shape
    small = rng.normal(0.0, 1.0, (max(2, h // cell_px), max(2, w // cell_px))).astype(np.float32)
    import cv2
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC) * amp


def render_scene(seed: int = 0, surface: str = "paper", beam_px=None, beam_sigma_px: float = 5.0,
                 beam_strength: float = 1.0, burns_px=(), burn_radius_px: float = 10.0,
                 tip_px=None, tool_toward=(1.0, -0.3), tool_width_px: float = 25.0,
                 end_aspect: float = 0.9, saturated: bool = False, noise_sigma: float = 2.0,
                 width_px: int = WIDTH_PX, height_px: int = HEIGHT_PX) -> np.ndarray:
    """A bgr8 frame like the microscope's, with exact sub-pixel placement of beam and tip.

    The beam adds mostly red light in proportion to the local albedo (dim on a burn), as
    hardware_sim does. The tool is an anti-aliased band from tip_px out through the border along tool_toward,
    ending in a half-ellipse centred on the tip whose semi-axis along the shaft is end_aspect x the
    half width (a flat end face seen at an angle, as hardware_sim draws it; 0: square end).
    """
    rng = np.random.default_rng(seed)
    h, w = height_px, width_px
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)  # pixel (r, c) has centre (u, v) = (c, r)
    if saturated:
        img = 250.0 + _smooth_noise(rng, (h, w), 50, 3.0)[..., None] + np.zeros((1, 1, 3), np.float32)
        img += rng.normal(0, noise_sigma, (h, w, 3)).astype(np.float32)
        return np.clip(img, 0, 255).astype(np.uint8)
    if surface == "paper":
        base = np.array(PAPER_BGR, np.float32)
        img = base + (_smooth_noise(rng, (h, w), 40, 4.0) + _smooth_noise(rng, (h, w), 6, 3.0))[..., None]
    elif surface == "retina":
        base = np.array(RETINA_BGR, np.float32)
        img = base * (1.0 + _smooth_noise(rng, (h, w), 60, 0.06))[..., None]
        # A few vessels: sinuous dark-red bands.
        for _ in range(4):
            v0, a, f, ph = rng.uniform(0, h), rng.uniform(20, 80), rng.uniform(0.002, 0.01), rng.uniform(0, 6)
            half = rng.uniform(3, 7)
            centre = v0 + a * np.sin(f * uu + ph) + (uu - w / 2) * rng.uniform(-0.4, 0.4)
            cov = np.clip(half + 0.5 - np.abs(vv - centre), 0, 1)[..., None]
            img = img * (1 - cov) + np.array(VESSEL_BGR, np.float32) * cov
    else:
        raise ValueError(f"surface must be 'paper' or 'retina', got {surface!r}")
    albedo = np.ones((h, w), np.float32)
    for bu, bv in burns_px:
        r = np.hypot(uu - bu, vv - bv)
        albedo *= 1.0 - (1.0 - BURN_ALBEDO) * np.clip(burn_radius_px + 1.5 - r, 0, 3) / 3
    img *= albedo[..., None]
    if beam_px is not None:
        g = beam_strength * np.exp(-((uu - beam_px[0]) ** 2 + (vv - beam_px[1]) ** 2) / (2 * beam_sigma_px ** 2))
        g = g[..., None]
        img = img * (1 + g * np.array(BEAM_GAIN_BGR, np.float32))
    if tip_px is not None:
        d = np.asarray(tool_toward, np.float64)
        d /= np.linalg.norm(d)
        s = (uu - tip_px[0]) * d[0] + (vv - tip_px[1]) * d[1]   # along the tool, 0 at the tip
        t = -(uu - tip_px[0]) * d[1] + (vv - tip_px[1]) * d[0]  # across
        half = tool_width_px / 2
        band = np.abs(t) - half
        if end_aspect > 0:
            b = end_aspect * half
            f = (s / b) ** 2 + (t / half) ** 2 - 1
            grad = 2 * np.sqrt((s / b ** 2) ** 2 + (t / half ** 2) ** 2) + 1e-9
            cap = f / grad  # first-order signed distance to the ellipse
            dist = np.where(s >= 0, band, np.minimum(np.maximum(band, -s), cap))
        else:
            dist = np.maximum(band, -s)
        cov = np.clip(0.5 - dist, 0, 1)[..., None]
        shade = 1.0 + 0.6 * np.exp(-((t / half - 0.3) / 0.28) ** 2)[..., None]  # a specular stripe
        img = img * (1 - cov) + np.array(TOOL_BGR, np.float32) * shade * cov
    img += rng.normal(0, noise_sigma, (h, w, 3)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)
