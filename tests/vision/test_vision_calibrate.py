import json

import numpy as np
import pytest

from services.vision.calibrate import (CalibrationResult, calibrate, offset_to_angles, tip_positions_mm,
                                       tool_offset_mm)
from services.geometry.camera import dlt_projection, reprojection_errors, triangulate
from orchestrator.bench.synthetic import calibration_data

TOL_UM = 20.0


def _offset_error_um(res, data):
    return float(np.linalg.norm(res.tip_offset_mm - data.offset_true_mm) * 1e3)


def _noise_floor_px(data):
    """Mean reprojection error of DLT cameras fitted with the true offset: the best any offset gets."""
    tips = tip_positions_mm(data.p_mm, data.R, data.offset_true_mm)
    e = [reprojection_errors(dlt_projection(tips, x), tips, x) for x in (data.tip_left_px, data.tip_right_px)]
    return float(np.mean(np.concatenate(e)))


def test_offset_model_round_trip():
    off = tool_offset_mm(np.deg2rad(-0.12), np.deg2rad(-0.73), 54.16)
    tx, ty, l0 = offset_to_angles(off)
    assert np.allclose([tx, ty, l0], [np.deg2rad(-0.12), np.deg2rad(-0.73), 54.16])
    # The paper's offsets (-694, 115, 54153 um) are 0.12 and 0.73 degrees about x and y.
    tx, ty, _ = offset_to_angles([-0.694, 0.115, 54.153])
    assert np.rad2deg([abs(tx), abs(ty)]) == pytest.approx([0.12, 0.73], abs=0.01)


def test_exact_on_noise_free_data():
    d = calibration_data(seed=5, n=200, detect_noise_px=0.0, asap_noise_mm=0.0)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert _offset_error_um(res, d) < 0.1
    assert res.reprojection_after_px < 1e-3
    assert res.reprojection_before_px > 2.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_bend_with_realistic_noise(seed):
    # 900 samples = a 30 s scan at 30 Hz; tilts +-10 deg about the tool's two perpendicular axes.
    d = calibration_data(seed=seed, n=900, detect_noise_px=0.5, asap_noise_mm=0.005)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert _offset_error_um(res, d) < TOL_UM
    assert res.converged
    assert res.reprojection_after_px < 0.5 * res.reprojection_before_px
    # At the noise floor (detector noise plus the ASAP noise seen through the cameras) ...
    assert res.reprojection_after_px <= 1.02 * _noise_floor_px(d)
    # ... which is within 1.5x the combined per-axis noise's expected norm (1.25 sigma).
    sigma_px = np.hypot(0.5, 0.005 * np.sqrt(5 / 3) / 0.012)
    assert res.reprojection_after_px <= 1.5 * 1.25 * sigma_px
    assert np.all(res.offset_std_mm < 0.012)  # the data pinned the offset down, and says so
    assert res.inliers == res.samples and not res.notes


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_bend_with_one_pixel_noise_and_a_longer_scan(seed):
    d = calibration_data(seed=seed, n=1800, detect_noise_px=1.0)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert _offset_error_um(res, d) < TOL_UM
    assert res.reprojection_after_px < res.reprojection_before_px


def test_robust_gate_drops_failed_detections():
    d = calibration_data(seed=3, n=900, outlier_fraction=0.1)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    truth_inliers = (np.linalg.norm(d.tip_left_px - _proj(d.M_left, d), axis=1) < 5) & \
                    (np.linalg.norm(d.tip_right_px - _proj(d.M_right, d), axis=1) < 5)
    assert np.array_equal(res.inlier_mask, truth_inliers)
    assert _offset_error_um(res, d) < TOL_UM
    assert any("rejected" in n for n in res.notes)
    # Without the gate the outliers ruin the fit (capped: on such data the simplex wanders long).
    plain = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px, robust=False, max_evaluations=400)
    assert _offset_error_um(plain, d) > 3 * _offset_error_um(res, d)


def _proj(M, d):
    from services.geometry.camera import project
    return project(M, d.tip_true_mm)


def test_constant_orientation_leaves_the_offset_unobservable():
    # Without tilts the offset is a pure translation of all tips, which the DLT absorbs.
    d = calibration_data(seed=0, n=300, tilt_range_deg=0.0)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert np.max(res.offset_std_mm) > 1.0
    assert any("poorly determined" in n for n in res.notes)


def test_pivoting_about_a_fixed_rcm_leaves_the_offset_unobservable():
    # Tilt coupled to position makes R_i @ d_offset nearly affine in the tip: the DLT absorbs it too.
    d = calibration_data(seed=0, n=300, pivot_about_rcm_mm=20.0)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    assert np.max(res.offset_std_mm) > 0.1
    assert any("poorly determined" in n for n in res.notes)


def test_result_json_round_trip(tmp_path):
    d = calibration_data(seed=4, n=120)
    res = calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px)
    text = json.dumps(res.to_dict())
    back = CalibrationResult.from_dict(json.loads(text))
    assert np.array_equal(back.M_left, res.M_left) and np.array_equal(back.tip_offset_mm, res.tip_offset_mm)
    assert np.array_equal(back.inlier_mask, res.inlier_mask)
    path = tmp_path / "calibration.json"
    res.save(path)
    loaded = CalibrationResult.load(path)
    assert loaded.to_dict() == res.to_dict()
    # The loaded calibration triangulates the tip where the offset model puts it.
    X = triangulate(loaded.M_left, loaded.M_right, d.tip_left_px, d.tip_right_px)
    assert np.median(np.linalg.norm(X - loaded.tip_mm(d.p_mm, d.R), axis=1)) < 0.1
    assert np.allclose(loaded.tip_mm(d.p_mm[0], d.R[0]), loaded.tip_mm(d.p_mm, d.R)[0])


def test_rejects_bad_shapes():
    with pytest.raises(ValueError):
        calibrate(np.zeros((20, 3)), np.zeros((20, 3, 3)), np.zeros((20, 2)), np.zeros((19, 2)))
    with pytest.raises(ValueError):
        calibrate(np.zeros((5, 3)), np.zeros((5, 3, 3)), np.zeros((5, 2)), np.zeros((5, 2)))
