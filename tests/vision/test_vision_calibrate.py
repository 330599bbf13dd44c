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


def _lagged_data(seed: int, lag_s: float, n: int = 300):
    """Synthetic scan whose frames show each pose lag_s before it was measured (a moving platform)."""
    from services.geometry.camera import project
    from services.vision.calibrate import shift_poses
    d = calibration_data(seed=seed, n=n, detect_noise_px=0.3, asap_noise_mm=0.002)
    rng = np.random.default_rng(100 + seed)
    v = rng.normal(0.0, 6.0, (n, 3))            # mm/s: the scan's pace
    w = rng.normal(0.0, 0.15, (n, 3))           # rad/s: its tilting
    p_seen, R_seen = shift_poses(d.p_mm, d.R, v, w, lag_s)
    tips_seen = tip_positions_mm(p_seen, R_seen, d.offset_true_mm)
    xl = project(d.M_left, tips_seen) + rng.normal(0.0, 0.3, (n, 2))
    xr = project(d.M_right, tips_seen) + rng.normal(0.0, 0.3, (n, 2))
    return d, v, w, xl, xr


def test_image_lag_is_fitted_with_the_offset():
    d, v, w, xl, xr = _lagged_data(seed=3, lag_s=0.006)
    blind = calibrate(d.p_mm, d.R, xl, xr)
    res = calibrate(d.p_mm, d.R, xl, xr, v_mm_s=v, w_rad_s=w)
    assert res.image_lag_s == pytest.approx(0.006, abs=0.0005)
    assert _offset_error_um(res, d) < TOL_UM
    # the lag left out costs the offset several times more
    assert _offset_error_um(blind, d) > 3 * _offset_error_um(res, d)
    assert blind.image_lag_s == 0.0
    assert res.reprojection_after_px < blind.reprojection_after_px


def test_no_lag_fits_as_none():
    d, v, w, xl, xr = _lagged_data(seed=4, lag_s=0.0)
    res = calibrate(d.p_mm, d.R, xl, xr, v_mm_s=v, w_rad_s=w)
    assert abs(res.image_lag_s) < 0.0005
    assert _offset_error_um(res, d) < TOL_UM


def test_pose_velocities_of_a_uniform_motion():
    from scipy.spatial.transform import Rotation
    from services.vision.calibrate import pose_velocities
    t_ns = np.arange(6) * 33_333_333
    t_ns[4:] += 500_000_000                        # a gap: one-sided differences either side of it
    ts = t_ns * 1e-9
    p = np.outer(ts, [1.0, -2.0, 0.5])
    R = Rotation.from_rotvec(np.outer(ts, [0.0, 0.1, 0.2])).as_matrix()
    v, w = pose_velocities(t_ns, p, R)
    assert np.allclose(v, [1.0, -2.0, 0.5]) and np.allclose(w, [0.0, 0.1, 0.2])
    v1, _ = pose_velocities(t_ns[:1], p[:1], R[:1])
    assert np.all(v1 == 0.0)
