"""`algorithm: paper` in vision (docs/paper-baseline.md): the calibration is the paper's plain fixed-z DLT
and eqs. 1-4's Nelder-Mead fit, and the plane the RANSAC fit of the stereo-triangulated beam spots."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from orchestrator.bench.synthetic import calibration_data, stereo_rig
from services.geometry.camera import dlt_projection, project, reprojection_errors, triangulate
from services.geometry.plane import fit_plane
from services.vision.calibrate import calibrate, tip_positions_mm
from services.vision.pipeline import PAPER_FIXED_L0_MM, FramePipeline, PairResult, VisionHistory
from tests.vision.test_vision_reconstruct import _history_of_sweep, _sweep_on_probe_ray


def _scan_history(d, xl, xr, mean_shift_mm=0.0):
    """A calibration scan's frame pairs in a history: the tip found in both images, each with the ASAP
    sample filed with it and (as the node makes them) a mean pose over the trigger's window."""
    hist = VisionHistory()
    for k in range(len(d.p_mm)):
        res = PairResult(None, None, False, "not_found", None, xl[k], xr[k], True, None)
        stamp = 1_000_000_000 + k * 33_333_333
        hist.add(stamp, res, (d.p_mm[k], d.R[k]))
        hist.set_mean_pose(stamp, (d.p_mm[k] + mean_shift_mm, d.R[k]))
    return hist


def test_paper_calibration_is_the_plain_dlt_and_nelder_mead_fit():
    """On a scan with 5 % failed detections: the paper's calibration is calibrate(robust=False) on the
    detections and the frames' own ASAP samples, the fixed-z DLT's error as `before`; no gate, no lag,
    nothing kept for a later refinement. The project's gated fit of the same data is another result."""
    d = calibration_data(seed=11, n=200, detect_noise_px=0.4, asap_noise_mm=0.003, outlier_fraction=0.05)
    hist = _scan_history(d, d.tip_left_px, d.tip_right_px, mean_shift_mm=0.05)
    cal, report = hist.calibrate(0, 10 ** 12, 7, algorithm="paper")
    plain = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px, robust=False, l0_nominal_mm=56.0)
    assert plain.l0_nominal_mm == PAPER_FIXED_L0_MM == 56.0    # II.B: "a fixed z-axis offset ... of 56.0 mm"
    assert np.allclose(cal.M_left, plain.M_left) and np.allclose(cal.M_right, plain.M_right)
    assert np.allclose(cal.tip_offset_mm, plain.tip_offset_mm)
    assert cal.image_lag_s == 0.0 and report["algorithm"] == "paper" and report["image_lag_ms"] == 0.0
    assert report["inliers"] == report["samples"] == 200          # every detection kept
    assert hist.last_calibration.algorithm == "paper" and hist.calibration_points is None
    # `before`: both cameras by DLT with the paper's fixed offset [0, 0, 56] (eq. 2 without the fit)
    tips0 = tip_positions_mm(d.p_mm, d.R, np.array([0.0, 0.0, plain.l0_nominal_mm]))
    before = np.mean(np.concatenate([reprojection_errors(dlt_projection(tips0, x), tips0, x)
                                     for x in (d.tip_left_px, d.tip_right_px)]))
    assert cal.reprojection_before_px == pytest.approx(before)
    assert cal.reprojection_after_px < cal.reprojection_before_px
    gated = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert gated.inliers < 200
    assert np.linalg.norm(gated.tip_offset_mm - cal.tip_offset_mm) > 0.01   # the gate changes the answer


def test_paper_calibration_refuses_an_unknown_algorithm():
    d = calibration_data(seed=12, n=40)
    with pytest.raises(ValueError, match="unknown algorithm"):
        _scan_history(d, d.tip_left_px, d.tip_right_px).calibrate(0, 10 ** 12, 1, algorithm="nope")


def test_paper_reconstruction_is_ransac_on_the_stereo_spots_and_refines_nothing():
    """Good poses and a 0.1 deg matrix error: micron's reconstruction places the spots on the probe's
    ray (and refines the matrices); the paper's triangulates them (eq. 5) and fits RANSAC to those."""
    rng = np.random.default_rng(7)
    M_l, M_r = stereo_rig()
    p, R, off, hits = _sweep_on_probe_ray(rng)
    xl = project(M_l, hits) + rng.normal(0, 0.2, (len(hits), 2))
    xr = project(M_r, hits) + rng.normal(0, 0.2, (len(hits), 2))
    M_r = np.vstack([cv2.getRotationMatrix2D((400.0, 300.0), 0.1, 1.0), [0, 0, 1]]) @ M_r
    outcomes = {}
    for algorithm in ("micron", "paper"):
        hist = _history_of_sweep(M_l, M_r, xl, xr, p, R)
        pipe = FramePipeline()
        pipe.set_calibration(M_l, M_r, off)
        surf, report = hist.reconstruct(0, 10 ** 12, pipe, 1, algorithm=algorithm)
        outcomes[algorithm] = (surf, report, pipe)
    assert outcomes["micron"][1]["points"] == "probe_ray"
    surf, report, pipe = outcomes["paper"]
    assert report["points"] == "stereo" and report["algorithm"] == "paper" and not report["matrices_refined"]
    assert np.array_equal(pipe.M_right, M_r)                      # the calibration's matrices, as they were
    stereo = fit_plane(triangulate(M_l, M_r, xl, xr), threshold_mm=0.05)
    assert np.allclose(surf.normal, stereo.normal) and np.allclose(surf.point_mm, stereo.point_mm)
    assert not np.allclose(surf.normal, outcomes["micron"][0].normal, atol=1e-4)
