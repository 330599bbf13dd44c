"""The post-operative photograph, registered through the software's own camera matrix and plane."""
from __future__ import annotations

import numpy as np

from hardware_sim import World
from services.scoring.photo import score_photo


def _burnt_world(offsets_uv_mm):
    """An ideal clamped world with burns drawn at known surface points; (world, their ASAP mm)."""
    w = World.from_scenario("clamped", seed=1, fidelity="ideal")
    w.step()
    t = w.truth()
    pose = w.eye.pose(w.t_s)
    hit_e = pose.to_eye(t.beam_hit_mm)
    pts = []
    for du, dv in offsets_uv_mm:
        X_e = hit_e + np.array([du, dv, 0.0])
        w.texture.draw_burn(X_e[:2], 0.2, w.params.render.burn_edge_um * 1e-3, w._burn_bgr)
        pts.append(pose.to_world(X_e))
    return w, np.array(pts)


def _plane(w):
    T = w.eye.pose(w.t_s).T
    return T[:3, 3], T[:3, 0], T[:3, 1]          # a point, u and v of the slide's plane (eye x, y)


def test_burns_found_where_the_cameras_and_plane_put_them_and_a_shared_shift_not_counted():
    ring = [(0.5 * np.cos(a), 0.5 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    w, burns_mm = _burnt_world(ring)
    photo = w.postop_photo()
    assert photo.shape == (600, 800, 3)
    p0, U, V = _plane(w)
    p0 = p0 + ((burns_mm[0] - p0) @ np.cross(U, V)) * np.cross(U, V)     # the plane through the burns
    M = w.cameras[0].M
    res = score_photo(photo, M, p0, U, V, burns_mm)
    assert res.summary.burnt == 8 and np.nanmax(res.errors_um) < 8.0
    # targets 60 um off their burns: that is measured
    off = score_photo(photo, M, p0, U, V, burns_mm + 0.06 * U)
    assert np.allclose(off.errors_um, 60.0, atol=8.0)
    # the software's whole frame shifted by 0.2 mm (cameras, plane and targets alike): not an error
    d = np.array([0.2, -0.1, 0.05])
    M_shift = M @ np.vstack([np.hstack([np.eye(3), d[:, None]]), [0, 0, 0, 1]])    # px of x in the shifted frame
    shifted = score_photo(photo, M_shift, p0 - d, U, V, burns_mm - d)
    assert shifted.summary.burnt == 8 and np.nanmax(shifted.errors_um) < 8.0


def test_the_photographs_error_at_the_burns_true_centres():
    from hardware_sim.laser import Burn
    from hardware_sim.render import distort_points
    from services.scoring.photo import view_errors_um

    ring = [(0.5 * np.cos(a), 0.5 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    w, burns_mm = _burnt_world(ring)
    p0, U, V = _plane(w)
    n = np.cross(U, V)
    p0 = p0 + ((burns_mm[0] - p0) @ n) * n
    M = w.cameras[0].M
    px = w.cameras[0].project(burns_mm)
    assert np.nanmax(view_errors_um(px, M, p0, U, V, burns_mm)) < 1e-6
    assert np.allclose(view_errors_um(px, M, p0, U, V, burns_mm + 0.06 * U - 0.08 * V), 100.0, atol=1e-6)
    d = np.array([0.2, -0.1, 0.05])        # the software's whole frame shifted: not counted
    M_shift = M @ np.vstack([np.hstack([np.eye(3), d[:, None]]), [0, 0, 0, 1]])
    assert np.nanmax(view_errors_um(px, M_shift, p0 - d, U, V, burns_mm - d)) < 1e-6
    missing = px.copy()
    missing[2] = np.nan                    # a target with no burn has no error
    e = view_errors_um(missing, M, p0, U, V, burns_mm)
    assert np.isnan(e[2]) and np.isfinite(np.delete(e, 2)).all()

    # the world says where its photograph shows each burn: the pinhole pixel, then the lens
    pose = w.eye.pose(w.t_s)
    for i, X in enumerate(burns_mm):
        X_e = pose.to_eye(X)
        w.laser.burns.append(Burn(i + 7, 0, X, X_e, X_e[:2], np.array([0.0, 0.0, 1.0])))
    ids, seen = w.postop_burns_px()
    assert ids == list(range(7, 13)) and np.allclose(seen, px, atol=1e-6)     # ideal: no distortion
    real = World.from_scenario("clamped", seed=1, fidelity="realistic")
    real.laser.burns.extend(w.laser.burns)
    pose = real.eye.pose(real.t_s)
    X = np.array([pose.to_world(b.center_eye_mm) for b in w.laser.burns])
    want = distort_points(real.cameras[0], real.params.realism.distortion, 0, real.cameras[0].project(X))
    _, got = real.postop_burns_px()
    assert np.allclose(got, want) and np.abs(got - real.cameras[0].project(X)).max() > 1e-3   # small this near the centre
