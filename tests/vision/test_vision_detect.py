"""Detectors on the tests' own synthetic frames (orchestrator.bench.synthetic.render_scene)."""
import numpy as np
import pytest

from services.vision.beam import BEAM_REASONS, BeamParams, detect_beam
from services.vision.pipeline import FramePipeline
from services.vision.tip import TipDetection, TipParams, detect_tip, end_aspect_for_axis, tip_px_with_aspect
from services.geometry.camera import project, triangulate
from orchestrator.bench.synthetic import render_scene, stereo_rig


def _scene(rng, i, surface, end_aspect=0.9, burns=True, beam_gap=(25, 60)):
    tip = np.array([rng.uniform(250, 550), rng.uniform(200, 400)])
    ang = rng.uniform(-0.6, 0.6)
    d = np.array([np.cos(ang), np.sin(ang)])  # the shaft runs out to the right border
    beam = tip - d * rng.uniform(*beam_gap)   # the beam lands ahead of the tip, along the probe
    bl = [tip + rng.uniform(-150, 150, 2) for _ in range(4)] if burns else []
    # Burns well clear of the tool and beam (a burn under the tip end is a known limitation).
    bl = [b for b in bl if np.linalg.norm(b - tip) > 40 and np.linalg.norm(b - beam) > 40
          and abs((b - tip) @ np.array([-d[1], d[0]])) > 30]
    img = render_scene(i, surface, beam_px=beam, tip_px=tip, tool_toward=d, burns_px=bl,
                       end_aspect=end_aspect, beam_sigma_px=rng.uniform(4, 6))
    return img, beam, tip, d


@pytest.mark.parametrize("surface", ["paper", "retina"])
def test_beam_subpixel(surface):
    rng = np.random.default_rng(10)
    errs, dim = [], 0
    for i in range(12):
        img, beam, _, _ = _scene(rng, i, surface)
        b = detect_beam(img)
        if surface == "retina" and b.reason == "low_contrast":
            dim += 1  # on a dark vessel the spot is no redder than the fundus beside it
            continue
        assert b.valid and b.reason == "ok", b
        assert b.contrast > 40 and 20 < b.area_px < 250
        errs.append(b.uv_px - beam)
    assert dim <= 2
    err = np.linalg.norm(np.array(errs), axis=1)
    if surface == "paper":
        assert err.max() < 0.3
    else:  # a vessel under the spot dims part of it, which pulls the centre
        assert np.median(err) < 0.35 and np.mean(err < 1.0) >= 0.8 and err.max() < 3.0


def test_beam_partly_hidden_by_the_tip_stays_centred():
    rng = np.random.default_rng(11)
    for i in range(6):
        img, beam, _, _ = _scene(rng, i, "paper", beam_gap=(16, 19))
        b = detect_beam(img)
        assert b.valid
        assert np.hypot(*(b.uv_px - beam)) < 0.5


def test_beam_not_found_without_beam():
    img = render_scene(3, "paper", tip_px=(400, 300), tool_toward=(1, 0.2), burns_px=[(300, 200)])
    b = detect_beam(img)
    assert not b.valid and b.reason == "not_found"
    assert np.isnan(b.u_px)
    img = render_scene(4, "retina", tip_px=(400, 300), tool_toward=(1, 0.2))
    assert detect_beam(img).reason == "not_found"


def test_beam_saturated_frame():
    img = render_scene(5, "paper", beam_px=(300, 300), tip_px=(320, 300), saturated=True)
    assert detect_beam(img).reason == "saturated"
    assert detect_tip(img).reason == "saturated"


def test_beam_on_a_burn_is_low_contrast():
    # The beam's reflection scales with the albedo: on a burn it is a quarter as bright.
    for surface in ("paper", "retina"):
        img = render_scene(6, surface, beam_px=(400.3, 300.2), burns_px=[(400.0, 300.0)],
                           tip_px=(440, 320), tool_toward=(1, 0.5))
        b = detect_beam(img)
        assert not b.valid and b.reason == "low_contrast", (surface, b)
        assert np.hypot(b.u_px - 400.3, b.v_px - 300.2) < 2.0


def test_beam_two_spots_are_ambiguous():
    img = render_scene(7, "paper", beam_px=(300.0, 300.0), tip_px=(350, 330), tool_toward=(1, 0.6))
    second = render_scene(7, "paper", beam_px=(520.0, 180.0), tip_px=(350, 330), tool_toward=(1, 0.6))
    both = np.minimum(img, second)  # keep both red spots (red raises R, lowers G and B)
    both[..., 2] = np.maximum(img[..., 2], second[..., 2])
    b = detect_beam(both)
    assert b.reason == "ambiguous" and not b.valid


def test_beam_hint_window():
    img = render_scene(8, "paper", beam_px=(300.4, 310.6), tip_px=(330, 330), tool_toward=(1, 0.7))
    near = detect_beam(img, hint_px=(305, 305))
    assert near.valid and np.hypot(near.u_px - 300.4, near.v_px - 310.6) < 0.2
    far = detect_beam(img, hint_px=(600, 100))
    assert far.reason == "not_found"


def test_reasons_are_the_protocol_strings():
    assert BEAM_REASONS == ("ok", "not_found", "saturated", "low_contrast", "ambiguous")


@pytest.mark.parametrize("surface", ["paper", "retina"])
@pytest.mark.parametrize("end_aspect", [0.0, 0.9, 1.0])
def test_tip_subpixel(surface, end_aspect):
    rng = np.random.default_rng(20)
    errs = []
    for i in range(10):
        img, _, tip, d = _scene(rng, i, surface, end_aspect=end_aspect)
        t = detect_tip(img, params=TipParams(end_aspect=end_aspect))
        assert t.valid and t.reason == "ok"
        assert abs(t.width_px - 25.0) < 1.0
        assert abs(abs(t.axis @ d) - 1) < 1e-3
        assert t.axis @ d < 0  # points from the border toward the tip
        errs.append(t.uv_px - tip)
    err = np.linalg.norm(errs, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.6
    assert err.max() < (1.5 if surface == "paper" else 2.0)  # a vessel across the shaft's end


def test_tip_ignores_burns_and_picks_the_tool():
    # Round dark burns, some touching the border, but only the tool is long.
    burns = [(200, 150), (600, 450), (10, 300), (400, 595), (790, 100)]
    img = render_scene(9, "paper", tip_px=(380.3, 260.8), tool_toward=(-1, -1), burns_px=burns)
    t = detect_tip(img)
    assert t.valid and np.hypot(t.u_px - 380.3, t.v_px - 260.8) < 0.6
    only_burns = render_scene(9, "paper", burns_px=burns)
    assert detect_tip(only_burns).reason == "not_found"


def test_tip_hint_tracks_and_falls_back():
    img1 = render_scene(12, "paper", tip_px=(400.0, 300.0), tool_toward=(1, 0.4))
    img2 = render_scene(13, "paper", tip_px=(404.5, 302.0), tool_toward=(1, 0.41))
    t1 = detect_tip(img1)
    t2 = detect_tip(img2, hint=t1)
    assert t2.valid and np.hypot(t2.u_px - 404.5, t2.v_px - 302.0) < 0.6
    img3 = render_scene(14, "paper", tip_px=(250.0, 200.0), tool_toward=(1, 0.6))
    t3 = detect_tip(img3, hint=t1)  # moved far: the full search finds it
    assert t3.valid and np.hypot(t3.u_px - 250.0, t3.v_px - 200.0) < 0.6
    assert isinstance(t3, TipDetection)


def test_end_aspect_for_axis():
    d = np.array([np.sin(np.deg2rad(25)), 0.0, -np.cos(np.deg2rad(25))])
    assert end_aspect_for_axis(d) == pytest.approx(np.cos(np.deg2rad(25)))
    assert end_aspect_for_axis(d, [0.0, 0.0, 200.0], [0.0, 0.0, 0.0]) == pytest.approx(np.cos(np.deg2rad(25)))


def test_pipeline_triangulates_beam_and_tip():
    M_l, M_r = stereo_rig()
    beam_mm = np.array([0.2, -0.1, 0.0])
    tip_mm = np.array([0.6, 0.3, 1.0])
    pl, pr = project(M_l, [beam_mm, tip_mm]), project(M_r, [beam_mm, tip_mm])
    d = np.array([1.0, 0.5]) / np.hypot(1.0, 0.5)
    left = render_scene(15, "paper", beam_px=pl[0], tip_px=pl[1], tool_toward=d)
    right = render_scene(16, "paper", beam_px=pr[0], tip_px=pr[1], tool_toward=d)
    det = FramePipeline()
    det.set_calibration(M_l, M_r)
    out = det.process(left, right)
    assert out.beam_valid and out.tip_valid and out.beam_reason == "ok"
    # 0.1 px in each image is about 1 um laterally and 10 um in depth with a 23 mm base.
    assert np.linalg.norm(out.beam_mm[:2] - beam_mm[:2]) < 0.005 and abs(out.beam_mm[2] - beam_mm[2]) < 0.05
    assert np.linalg.norm(out.tip_mm[:2] - tip_mm[:2]) < 0.02 and abs(out.tip_mm[2] - tip_mm[2]) < 0.2
    again = det.process(left, right)  # from the hints now
    assert np.allclose(again.beam_mm, out.beam_mm, atol=1e-6)
    assert np.allclose(triangulate(M_l, M_r, again.tip_left.uv_px, again.tip_right.uv_px)[0], again.tip_mm)


def test_bad_image_rejected():
    with pytest.raises(ValueError):
        detect_beam(np.zeros((600, 800), np.uint8))
    with pytest.raises(ValueError):
        detect_tip(np.zeros((600, 800, 3), np.float32))


def test_beam_params_thresholds_order():
    P = BeamParams()
    assert P.min_contrast_found < P.min_contrast_ok


def test_tip_px_with_aspect_matches_redetection():
    img = render_scene(17, "paper", tip_px=(420.3, 310.6), tool_toward=(1, 0.45), end_aspect=0.85)
    t09 = detect_tip(img, params=TipParams(end_aspect=0.9))
    t085 = detect_tip(img, params=TipParams(end_aspect=0.85))
    assert t09.end_aspect == 0.9
    assert np.allclose(tip_px_with_aspect(t09, 0.85), t085.uv_px, atol=0.02)
    assert np.hypot(*(t085.uv_px - [420.3, 310.6])) < 0.5


@pytest.mark.parametrize("move_px", [(9.0, 0.0), (0.0, 9.0), (-6.0, 7.0)])
def test_tip_tracked_from_last_detection_does_not_lag(move_px):
    """Refined straight from the last frame's tip and axis, after the tool moved 9 px along or
    across the shaft: the second pass re-centres the strip, so the tip is as accurate as a full
    search (one pass left 2 px of lag on the simulator's sweeps)."""
    d = np.array([1.0, 0.4]) / np.hypot(1.0, 0.4)   # the shaft runs out toward the right border
    n = np.array([-d[1], d[0]])
    tip0 = np.array([400.0, 300.0])
    tip1 = tip0 - move_px[0] * d + move_px[1] * n      # along: toward the tip (out of the shaft)
    t0 = detect_tip(render_scene(21, "paper", tip_px=tip0, tool_toward=d))
    img1 = render_scene(22, "paper", tip_px=tip1, tool_toward=d)
    tracked, full = detect_tip(img1, hint=t0), detect_tip(img1)
    assert tracked.valid and full.valid
    assert np.hypot(*(tracked.uv_px - tip1)) < 0.3
    assert np.hypot(*(tracked.uv_px - full.uv_px)) < 0.15


def test_coarse_frame_parts_match_the_whole_view():
    """A window of the coarse view resized alone equals that window of the whole view, so a
    tracked frame that never makes the whole view sees the same pixels."""
    import cv2
    from services.vision.coarse import CoarseFrame
    img = render_scene(23, "retina", beam_px=(300.2, 250.7), tip_px=(420.0, 330.0), tool_toward=(1, 0.3))
    whole = cv2.resize(img, (200, 150), interpolation=cv2.INTER_LINEAR)
    for box in ((0, 150, 0, 200), (10, 40, 57, 91), (140, 150, 190, 200)):
        y0, y1, x0, x1 = box
        assert np.array_equal(CoarseFrame(img).region(*box), whole[y0:y1, x0:x1])
    f = CoarseFrame(img)
    assert np.array_equal(f.small, whole) and np.array_equal(f.region(10, 40, 57, 91), whole[10:40, 57:91])
    bright, saturated = f.stats(245, 0.5)
    assert not saturated and 150 < bright < 256
    flash = np.full_like(img, 250)
    assert CoarseFrame(flash).stats(245, 0.5)[1]


@pytest.mark.parametrize("tip_px, toward", [((-40.0, 250.0), (1.0, 0.3)), ((300.0, 640.0), (0.2, -1.0)),
                                            ((850.0, 120.0), (-1.0, 0.5))])
def test_a_shaft_whose_tip_is_out_of_view_is_no_tip(tip_px, toward):
    """The tip beyond the border, the shaft across the view: its end in the image is the border's, so
    no tip (before: a "tip" ~10 px inside the edge, the end cap's length; on the realistic rig's scan
    such detections were 50-900 px from the true tip). A real tip close to the border is still one."""
    img = render_scene(31, "paper", tip_px=tip_px, tool_toward=toward)
    t = detect_tip(img)
    assert not t.valid and t.reason == "cut_by_border", t
    near = render_scene(32, "paper", tip_px=(16.0, 300.0), tool_toward=(1.0, 0.2))
    t = detect_tip(near)
    assert t.valid and np.hypot(t.u_px - 16.0, t.v_px - 300.0) < 1.0, t
