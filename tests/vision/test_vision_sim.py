"""Detectors and calibration on frames rendered by hardware_sim, scored against its ground truth."""
import numpy as np
import pytest

pytest.importorskip("hardware_sim.world")

from hardware_sim.world import World  # noqa: E402

from services.vision.calibrate import calibrate  # noqa: E402
from services.vision.beam import detect_beam  # noqa: E402
from services.vision.pipeline import FramePipeline  # noqa: E402
from services.vision.tip import TipParams, detect_tip, end_aspect_for_axis, tip_px_with_aspect  # noqa: E402
from services.geometry.camera import project  # noqa: E402
from orchestrator.bench.simdata import scan  # noqa: E402


def _tip_params(R):
    """end_aspect from the ASAP rotation alone (nominal axis, view straight down), as before calibration."""
    return TipParams(end_aspect=end_aspect_for_axis(R @ np.array([0.0, 0.0, 1.0])))


@pytest.fixture(scope="module")
def clamped_frames():
    w = World.from_scenario("clamped", seed=1)
    return list(scan(24, seed=1, world=w))


def test_beam_within_a_third_of_a_pixel(clamped_frames):
    errs = []
    for smp in clamped_frames:
        tr = smp.truth
        for M, img in ((tr.M_left, smp.left), (tr.M_right, smp.right)):
            b = detect_beam(img)
            assert b.valid and b.reason == "ok", b
            errs.append(b.uv_px - project(M, tr.beam_hit_mm)[0])
    err = np.linalg.norm(errs, axis=1)
    assert err.max() < 0.35 and np.sqrt(np.mean(err ** 2)) < 0.2


def test_tip_near_the_true_tip_and_its_noise(clamped_frames):
    errs = []
    for smp in clamped_frames:
        tr = smp.truth
        for M, img in ((tr.M_left, smp.left), (tr.M_right, smp.right)):
            t = detect_tip(img, params=_tip_params(smp.R))
            if not t.valid:
                continue
            errs.append(t.uv_px - project(M, tr.tip_mm)[0])
    errs = np.array(errs)
    assert len(errs) >= 0.95 * 2 * len(clamped_frames)
    assert np.linalg.norm(errs, axis=1).max() < 1.5
    # Detector noise (about the mean: a constant offset is absorbed by the calibration).
    noise_px = errs.std(axis=0)
    assert np.all(noise_px < 0.35), noise_px
    assert np.linalg.norm(errs.mean(axis=0)) < 0.6


def _fire_into_next_exposure(w):
    """Fire 12 ms before the next trigger so the 20 ms pulse overlaps that frame's 10 ms exposure."""
    w.set_laser_armed(True)
    while w._next_frame_tick - w._n != 12:
        w.step()
    assert w.request_fire() is not None


@pytest.mark.parametrize("scenario", ["clamped", "phantom"])
def test_saturated_then_low_contrast_on_the_new_burn(scenario):
    w = World.from_scenario(scenario, seed=2)
    first = next(iter(scan(1, seed=2, world=w)))
    det = FramePipeline()
    out = det.process(first.left, first.right)
    assert out.beam_valid and out.tip_valid
    _fire_into_next_exposure(w)
    reasons = []
    for _ in range(4):
        while not w.step().frame_due:
            pass
        left, right = w.render_pair()
        out = det.process(left, right)
        reasons.append((w.truth().frame_saturated, out.beam_left.reason, out.beam_right.reason,
                        out.tip_left.reason))
    assert reasons[0] == (True, "saturated", "saturated", "saturated")
    for sat, bl, br, tl in reasons[1:]:
        assert not sat and bl == br == "low_contrast" and tl == "ok"


def test_phantom_beam_and_tip():
    w = World.from_scenario("phantom", seed=3)
    errs_b, errs_t, n = [], [], 0
    for smp in scan(10, seed=3, world=w):
        tr = smp.truth
        for M, img in ((tr.M_left, smp.left), (tr.M_right, smp.right)):
            n += 1
            b = detect_beam(img)
            if b.valid:
                errs_b.append(np.hypot(*(b.uv_px - project(M, tr.beam_hit_mm)[0])))
            t = detect_tip(img, params=_tip_params(smp.R))
            if t.valid:
                errs_t.append(np.hypot(*(t.uv_px - project(M, tr.tip_mm)[0])))
    assert len(errs_b) >= 0.9 * n and len(errs_t) >= 0.9 * n
    # On the retina a vessel under the spot dims part of it and pulls the centre.
    assert np.median(errs_b) < 0.5 and np.median(errs_t) < 1.0


def test_calibration_from_rendered_frames():
    # A short scan (the full 30 s, 900-sample scan recovers the bend within ~5-13 um; see the bench).
    w = World.from_scenario("clamped", seed=4)
    p, R, xl, xr = [], [], [], []
    for smp in scan(150, seed=4, world=w, settle_ticks=40):
        # Detected with the default end cap, as a live pipeline would, then corrected per frame
        # for the probe's tilt from the ASAP rotation (a fixed aspect would bias the offset).
        tl, tr = detect_tip(smp.left), detect_tip(smp.right)
        if tl.valid and tr.valid:
            k = end_aspect_for_axis(smp.R @ np.array([0.0, 0.0, 1.0]))
            p.append(smp.p_mm), R.append(smp.R)
            xl.append(tip_px_with_aspect(tl, k)), xr.append(tip_px_with_aspect(tr, k))
    res = calibrate(np.array(p), np.array(R), np.array(xl), np.array(xr))
    err_um = np.linalg.norm(res.tip_offset_mm - w.tool.offset_mm) * 1e3
    assert err_um < 40.0, (err_um, res.tip_offset_mm, w.tool.offset_mm)
    assert res.reprojection_after_px < 0.8 < res.reprojection_before_px
    assert np.all(res.offset_std_mm < 0.015)
