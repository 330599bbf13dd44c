import numpy as np
import pytest

from services.geometry.camera import (camera_centre_mm, dlt_projection, project, reprojection_errors,
                                      triangulate)
from orchestrator.bench.synthetic import stereo_rig


def _volume_points(rng, n):
    # The calibration volume: a 3 mm square, 0..3 mm above the surface.
    return np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(0, 3, n)])


def _same_camera(M_a, M_b):
    a = M_a / np.linalg.norm(M_a)
    b = M_b / np.linalg.norm(M_b)
    return min(np.abs(a - b).max(), np.abs(a + b).max())


def test_dlt_exact_on_noise_free_data():
    rng = np.random.default_rng(0)
    M_l, _ = stereo_rig()
    X = _volume_points(rng, 50)
    M = dlt_projection(X, project(M_l, X))
    assert reprojection_errors(M, X, project(M_l, X)).max() < 1e-6
    # The recovered matrix predicts unseen points in the volume as well.
    Y = _volume_points(rng, 20)
    assert np.abs(project(M, Y) - project(M_l, Y)).max() < 1e-5
    assert _same_camera(M, M_l) < 1e-6


def test_dlt_noisy_data_bounded_error():
    rng = np.random.default_rng(1)
    M_l, _ = stereo_rig()
    X = _volume_points(rng, 300)
    x = project(M_l, X) + rng.normal(0, 0.5, (300, 2))
    M = dlt_projection(X, x)
    err = reprojection_errors(M, X, x)
    # Mean of a 2D Gaussian's norm is 1.25 sigma; the fit can only do slightly better on its own data.
    assert 0.5 < err.mean() < 0.7
    Y = _volume_points(rng, 100)
    assert np.abs(project(M, Y) - project(M_l, Y)).max() < 0.3


def test_dlt_rejects_bad_input():
    with pytest.raises(ValueError):
        dlt_projection(np.zeros((5, 3)), np.zeros((5, 2)))
    with pytest.raises(ValueError):
        dlt_projection(np.ones((10, 3)), np.zeros((10, 2)))
    with pytest.raises(ValueError):
        dlt_projection(np.zeros((10, 3)), np.zeros((9, 2)))


def test_triangulate_exact_and_noisy():
    rng = np.random.default_rng(2)
    M_l, M_r = stereo_rig()
    X = _volume_points(rng, 200)
    xl, xr = project(M_l, X), project(M_r, X)
    assert np.abs(triangulate(M_l, M_r, xl, xr) - X).max() < 1e-6
    sigma_px = 0.5
    Xn = triangulate(M_l, M_r, xl + rng.normal(0, sigma_px, xl.shape), xr + rng.normal(0, sigma_px, xr.shape))
    err = Xn - X
    # 12 um/px laterally; depth is amplified by height / base = 200 / 23.
    assert np.sqrt(np.mean(err[:, :2] ** 2)) < 0.012
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.012 * 200 / 23 * 1.2


def test_camera_centre():
    M_l, M_r = stereo_rig()
    assert np.allclose(camera_centre_mm(M_l), [-11.5, 0, 200], atol=1e-9)
    assert np.allclose(camera_centre_mm(M_r), [11.5, 0, 200], atol=1e-9)
