import cv2
import numpy as np
import pytest

from services.geometry.camera import project, triangulate
from services.geometry.plane import (Plane, apply_homography, fit_plane, pixels_to_plane_mm, plane_from_normal_point,
                                     plane_homography)
from orchestrator.bench.synthetic import stereo_rig


def _tilted_plane(tilt_deg=3.0, azimuth_deg=30.0, z0_mm=0.2):
    t, a = np.deg2rad(tilt_deg), np.deg2rad(azimuth_deg)
    n = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
    return plane_from_normal_point(n, [0.1, -0.2, z0_mm])


def _angle_deg(a, b):
    return np.rad2deg(np.arccos(np.clip(abs(a @ b), -1, 1)))


def _plane_points(plane, rng, n, half_mm=2.0):
    return plane.from_plane_mm(rng.uniform(-half_mm, half_mm, (n, 2)))


def test_plane_axes_and_orientation():
    p = plane_from_normal_point([0.02, -0.05, -1.0], [0, 0, 0])
    assert p.normal[2] > 0 and np.isclose(np.linalg.norm(p.normal), 1)
    for ax in (p.axis_u, p.axis_v):
        assert np.isclose(np.linalg.norm(ax), 1) and abs(ax @ p.normal) < 1e-12
    assert np.allclose(np.cross(p.axis_u, p.axis_v), p.normal)
    assert p.axis_u[0] > 0.99  # world +x projected onto the plane
    uv = np.array([[0.3, -1.2], [2.0, 0.5]])
    assert np.allclose(p.to_plane_mm(p.from_plane_mm(uv)), uv)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_rejects_30_percent_gross_outliers(seed):
    rng = np.random.default_rng(seed)
    truth = _tilted_plane()
    n_in, n_out = 700, 300
    inl = _plane_points(truth, rng, n_in) + rng.normal(0, 0.010, (n_in, 3))
    # Gross outliers: 0.5..2 mm off the plane on either side (failed beam matches).
    off = rng.uniform(0.5, 2.0, n_out) * rng.choice([-1, 1], n_out)
    out = _plane_points(truth, rng, n_out) + off[:, None] * truth.normal
    pts = np.vstack([inl, out])
    perm = rng.permutation(len(pts))
    fit = fit_plane(pts[perm], threshold_mm=0.05, seed=seed)
    assert _angle_deg(fit.normal, truth.normal) < 0.1
    assert np.array_equal(fit.inlier_mask, (perm < n_in))
    assert fit.inlier_count == n_in and fit.samples == n_in + n_out
    assert abs(truth.signed_distance_mm(fit.point_mm)[0]) < 0.005
    assert 0.007 < fit.rms_mm < 0.013
    assert fit.normal[2] > 0


def test_ransac_on_triangulated_beam_spots():
    # Realistic noise: 0.3 px in each image, triangulated; depth noise ~44 um with a 23 mm base.
    rng = np.random.default_rng(7)
    M_l, M_r = stereo_rig()
    truth = _tilted_plane(tilt_deg=4.0)
    X = _plane_points(truth, rng, 1200)
    xl = project(M_l, X) + rng.normal(0, 0.3, (1200, 2))
    xr = project(M_r, X) + rng.normal(0, 0.3, (1200, 2))
    xr[:300] += rng.uniform(15, 60, (300, 2)) * rng.choice([-1, 1], (300, 2))  # wrong matches
    P = triangulate(M_l, M_r, xl, xr)
    fit = fit_plane(P, threshold_mm=0.15, seed=0)
    assert _angle_deg(fit.normal, truth.normal) < 0.2
    assert fit.inlier_mask[300:].mean() > 0.98 and fit.inlier_mask[:300].mean() < 0.05
    assert fit.rms_mm < 0.06


def test_ransac_noise_free_is_exact():
    rng = np.random.default_rng(3)
    truth = _tilted_plane()
    fit = fit_plane(_plane_points(truth, rng, 50), threshold_mm=0.01)
    assert _angle_deg(fit.normal, truth.normal) < 1e-8 and fit.rms_mm < 1e-9


def test_fit_plane_bad_input():
    with pytest.raises(ValueError):
        fit_plane(np.zeros((2, 3)), 0.1)
    with pytest.raises(ValueError):
        fit_plane(np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)]), 0.1)


def test_homography_maps_plane_points_left_to_right():
    rng = np.random.default_rng(4)
    M_l, M_r = stereo_rig()
    plane = _tilted_plane(tilt_deg=8.0, z0_mm=0.5)
    H = plane_homography(M_l, M_r, plane)
    X = _plane_points(plane, rng, 200, half_mm=2.5)
    xl, xr = project(M_l, X), project(M_r, X)
    assert np.abs(apply_homography(H, xl) - xr).max() < 0.01
    # Same answer as OpenCV's estimate from projected plane points.
    H_cv, _ = cv2.findHomography(xl[:20], xr[:20], 0)
    assert np.abs(apply_homography(H_cv, xl) - apply_homography(H, xl)).max() < 0.01
    # cv2.perspectiveTransform agrees with the helper.
    assert np.allclose(cv2.perspectiveTransform(xl[None], H)[0], apply_homography(H, xl))
    # Off the plane the mapping is wrong: it is specific to this plane.
    assert np.abs(apply_homography(H, project(M_l, X + 0.5 * plane.normal)) -
                  project(M_r, X + 0.5 * plane.normal)).max() > 1.0


def test_pixels_to_plane_lifts_left_pixels():
    rng = np.random.default_rng(5)
    M_l, _ = stereo_rig()
    plane = _tilted_plane()
    X = _plane_points(plane, rng, 30)
    assert np.abs(pixels_to_plane_mm(M_l, plane, project(M_l, X)) - X).max() < 1e-9


def test_plane_intersect_and_dict_round_trip():
    plane = _tilted_plane()
    hit = plane.intersect_ray_mm([0.3, 0.1, 5.0], [0.1, 0.0, -1.0])
    assert abs(plane.signed_distance_mm(hit)[0]) < 1e-12
    assert plane.intersect_ray_mm([0, 0, 1], plane.axis_u) is None
    back = Plane.from_dict(plane.to_dict())
    assert np.array_equal(back.normal, plane.normal) and np.array_equal(back.axis_v, plane.axis_v)


def _sweep_on_probe_ray(rng, n=150, tilt_deg=25.0):
    """Platform poses of a beam sweep over the plane z = 0, and the true beam hits."""
    from scipy.spatial.transform import Rotation
    from orchestrator.bench.synthetic import neutral_rotation
    off = np.array([-0.69, 0.12, 54.14])
    R0 = neutral_rotation(tilt_deg)
    Rs, ps, hits = [], [], []
    for _ in range(n):
        R = Rotation.from_rotvec(np.deg2rad(rng.uniform(-4, 4, 3)) * [1, 1, 0]).as_matrix() @ R0
        axis = R @ off / np.linalg.norm(off)
        hit = np.array([*rng.uniform(-1.8, 1.8, 2), 0.0])
        tip = hit - 3.0 / abs(axis[2]) * axis          # 3 mm above the plane along the probe
        Rs.append(R), ps.append(tip - R @ off), hits.append(hit)
    return np.array(ps), np.array(Rs), off, np.array(hits)


def test_beam_on_probe_ray_is_exact_with_exact_data():
    from services.vision.reconstruct import beam_on_probe_ray_mm
    rng = np.random.default_rng(3)
    M_l, M_r = stereo_rig()
    p, R, off, hits = _sweep_on_probe_ray(rng)
    got = beam_on_probe_ray_mm(M_l, M_r, project(M_l, hits), project(M_r, hits), p, R, off)
    assert np.abs(got - hits).max() < 1e-6
    with pytest.raises(ValueError, match="differ in length"):
        beam_on_probe_ray_mm(M_l, M_r, project(M_l, hits), project(M_r, hits)[:-1], p, R, off)


def test_probe_ray_keeps_the_plane_level_where_stereo_depth_tilts_it():
    """A 0.1 deg roll of one camera's matrix (a DLT error well inside the calibration's noise) skews
    the stereo disparity across the field and tilts the triangulated plane by more than the 0.5 deg
    goal; on the probe's ray the same matrices tilt it by a quarter of that at most."""
    from services.vision.reconstruct import beam_on_probe_ray_mm
    rng = np.random.default_rng(4)
    M_l, M_r = stereo_rig()
    p, R, off, hits = _sweep_on_probe_ray(rng)
    xl = project(M_l, hits) + rng.normal(0, 0.2, (len(hits), 2))
    xr = project(M_r, hits) + rng.normal(0, 0.2, (len(hits), 2))
    roll = cv2.getRotationMatrix2D((400.0, 300.0), 0.1, 1.0)
    M_r_bad = np.vstack([roll, [0, 0, 1]]) @ M_r
    stereo = fit_plane(triangulate(M_l, M_r_bad, xl, xr), threshold_mm=0.05)
    on_ray = fit_plane(beam_on_probe_ray_mm(M_l, M_r_bad, xl, xr, p, R, off), threshold_mm=0.05)
    up = np.array([0.0, 0.0, 1.0])
    tilt_stereo, tilt_ray = _angle_deg(stereo.normal, up), _angle_deg(on_ray.normal, up)
    assert tilt_stereo > 0.5 and tilt_ray < 0.25 and tilt_ray < tilt_stereo / 4, (tilt_stereo, tilt_ray)


def test_mean_pose_averages_the_window_around_the_trigger():
    from scipy.spatial.transform import Rotation
    from services.vision.pipeline import mean_pose
    rng = np.random.default_rng(5)
    q0 = Rotation.from_euler("xyz", [10, -20, 30], degrees=True)
    samples = []
    for k in range(-20, 21):   # 1 kHz, moving at 1.5 mm/s along x, 5 um white noise
        p = np.array([1.5e-3 * k, 0.0, 0.0]) + rng.normal(0, 5e-3, 3)
        q = (Rotation.from_rotvec(rng.normal(0, 5e-5, 3)) * q0).as_quat()
        samples.append((1_000_000_000 + k * 1_000_000, p, q))
    p, R = mean_pose(samples, 1_000_000_000, half_ns=5_000_000)
    noise_um = [np.linalg.norm(mean_pose(samples, 1_000_000_000 + k * 1_000_000, half_ns=5_000_000)[0]
                               - [1.5e-3 * k, 0, 0]) * 1e3 for k in range(-10, 11)]
    assert np.mean(noise_um) < 5.0 * np.sqrt(3) / np.sqrt(11) * 1.6   # ~sqrt(11) below one sample's 8.7 um
    assert np.degrees(np.linalg.norm((Rotation.from_matrix(R) * q0.inv()).as_rotvec())) < 0.01
    assert mean_pose(samples, 5_000_000_000) is None


def test_refining_the_matrices_with_beam_spots_on_the_surface_removes_a_depth_scale_error():
    """Tip detections whose disparity drifts with the tip's height (as the end cap's does with the
    probe's tilt) give matrices with a depth-scale error; the sweep's beam spots, on the surface and
    on the probe's ray, put the surface back where it is."""
    from services.vision.calibrate import calibrate
    from services.vision.pipeline import VisionHistory
    from orchestrator.bench.synthetic import calibration_data
    rng = np.random.default_rng(6)
    data = calibration_data(seed=6, n=300, detect_noise_px=0.15, asap_noise_mm=0.001)
    h = data.tip_true_mm[:, 2]
    xr = data.tip_right_px + np.column_stack([0.05 * (h - h.mean()), np.zeros_like(h)])   # 0.05 px/mm drift
    res = calibrate(data.p_mm, data.R, data.tip_left_px, xr)
    hist = VisionHistory()
    hist.last_calibration = res
    hist.calibration_points = (data.tip_true_mm, data.tip_left_px, xr)
    surface = np.column_stack([rng.uniform(-1.8, 1.8, (120, 2)), np.zeros(120)])
    bl = project(data.M_left, surface) + rng.normal(0, 0.08, (120, 2))
    br = project(data.M_right, surface) + rng.normal(0, 0.08, (120, 2))
    check = np.column_stack([rng.uniform(-1.5, 1.5, (50, 2)), np.zeros(50)])
    err_um = lambda M_l, M_r: np.sqrt(np.mean(np.sum((triangulate(M_l, M_r, project(data.M_left, check),
                                                                  project(data.M_right, check)) - check) ** 2, 1))) * 1e3
    before = err_um(res.M_left, res.M_right)
    refined, _ = hist.refine(surface + rng.normal(0, 0.002, surface.shape), bl, br)
    after = err_um(refined.M_left, refined.M_right)
    assert before > 8.0 and after < before / 2, (before, after)
    assert np.allclose(refined.tip_offset_mm, res.tip_offset_mm)
    assert hist.last_calibration is refined and "refined" in refined.notes[-1]


def _history_of_sweep(M_l, M_r, xl, xr, p, R):
    from services.vision.pipeline import PairResult, VisionHistory
    hist = VisionHistory()
    X = triangulate(M_l, M_r, xl, xr)
    for k in range(len(p)):
        res = PairResult(xl[k], xr[k], True, "ok", X[k], None, None, False, None)
        hist.add(1_000_000_000 + k * 33_333_333, res, (p[k], R[k]))
    return hist


@pytest.mark.parametrize("pose_noise_mm, expect", [(0.0, "probe_ray"), (0.08, "stereo")])
def test_reconstruction_keeps_the_probe_ray_unless_the_poses_scatter_it(pose_noise_mm, expect):
    """Good poses: the spots on the probe's ray, which a 0.1 deg matrix error does not tilt. Poses that
    do not match their frames (80 um, a platform the frames see late or jerking): the ray spots
    scatter, and the stereo spots, which need only the two images, make the plane."""
    from services.vision.pipeline import FramePipeline
    rng = np.random.default_rng(7)
    M_l, M_r = stereo_rig()
    p, R, off, hits = _sweep_on_probe_ray(rng)
    xl = project(M_l, hits) + rng.normal(0, 0.2, (len(hits), 2))
    xr = project(M_r, hits) + rng.normal(0, 0.2, (len(hits), 2))
    if pose_noise_mm == 0.0:
        roll = cv2.getRotationMatrix2D((400.0, 300.0), 0.1, 1.0)
        M_r = np.vstack([roll, [0, 0, 1]]) @ M_r
    p = p + rng.normal(0, pose_noise_mm, p.shape)
    hist = _history_of_sweep(M_l, M_r, xl, xr, p, R)
    pipe = FramePipeline()
    pipe.set_calibration(M_l, M_r, off)
    surf, report = hist.reconstruct(0, 10 ** 12, pipe, 1)
    assert report["points"] == expect, report
    assert _angle_deg(surf.normal, np.array([0.0, 0.0, 1.0])) < 0.3
