"""The beam estimator between frames, on a synthetic trace: tremor moves the beam, ASAP sees it at 1 kHz
through a calibration bias, vision sees it at 30 Hz with noise, one frame late."""
import numpy as np
import pytest

from services.controller.kalman import BeamEstimator

TICK_NS = 1_000_000
FRAME_NS = 1e9 / 30.0


def synthetic_trace(seed=0, dur_s=6.0, tremor_rms_mm=0.100, bias_mm=(0.040, -0.030, 0.0), asap_noise_mm=0.005):
    """Beam truth: 8-12 Hz tremor, 100 µm RMS in the plane z=0. Geometry = truth - bias (|bias| 50 µm)
    plus ASAP noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(dur_s * 1e9 / TICK_NS)) * TICK_NS
    f = rng.uniform(8.0, 12.0, (2, 4))
    ph = rng.uniform(0.0, 2 * np.pi, (2, 4))
    amp = tremor_rms_mm / np.sqrt(4.0)  # 8 unit sines have mean square 4
    tremor = amp * np.sin(2 * np.pi * f[None] * t[:, None, None] * 1e-9 + ph[None]).sum(-1)
    truth = np.zeros((len(t), 3))
    truth[:, :2] = tremor
    geo = truth - np.asarray(bias_mm)
    geo[:, :2] += rng.normal(0.0, asap_noise_mm, (len(t), 2))
    return t, truth, geo, rng


def replay(est: BeamEstimator | None, seed=0, vision_noise_mm=0.010, stamp_at_arrival=False, **kw):
    """Feed the trace; return RMS errors (µm) vs truth of: the estimator, holding the last frame, geometry."""
    t, truth, geo, rng = synthetic_trace(seed, **kw)
    next_frame, pending, held = 0.0, None, None
    e_est, e_hold, e_geo = [], [], []
    for i, s in enumerate(t):
        capture = s >= next_frame
        if capture and pending is not None:  # the previous frame's result arrives with this frame
            frame_stamp, meas = pending
            est.update(s if stamp_at_arrival else frame_stamp, meas)
            held, pending = meas, None
        est.predict(s, geo[i])
        if capture:
            next_frame += FRAME_NS
            pending = (int(s), truth[i] + np.r_[rng.normal(0.0, vision_noise_mm, 2), 0.0])
        if s >= 0.5e9:  # after a short warm-up
            e_est.append(np.linalg.norm(est.estimate_mm - truth[i]))
            e_hold.append(np.linalg.norm(held - truth[i]))
            e_geo.append(np.linalg.norm(geo[i] - truth[i]))
    rms = lambda e: 1e3 * float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    return rms(e_est), rms(e_hold), rms(e_geo)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filter_beats_holding_the_last_frame(seed):
    f, hold, geo = replay(BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1)), seed=seed)
    print(f"\nseed {seed}: Kalman RMS {f:.1f} um, hold-last RMS {hold:.1f} um, geometry alone {geo:.1f} um")
    assert f < hold / 5
    assert f < geo / 3  # the bias is learnt
    assert f < 15.0


def test_velocity_model_also_beats_hold_last():
    f, hold, _ = replay(BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1), velocity=True))
    print(f"\nvelocity model: Kalman RMS {f:.1f} um, hold-last RMS {hold:.1f} um")
    assert f < hold / 5


def test_correcting_at_the_frame_stamp_matters():
    """Using the geometry at arrival instead of at the frame's stamp turns tremor into a false bias."""
    right, _, _ = replay(BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1)))
    wrong, _, _ = replay(BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1)), stamp_at_arrival=True)
    print(f"\nupdate at frame stamp {right:.1f} um, at arrival {wrong:.1f} um")
    assert right < wrong / 5


def test_bias_learnt_from_a_single_still_case():
    est = BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1))
    for k in range(200):
        est.predict(k * TICK_NS, [1.0, 2.0, 0.0])
        if k % 33 == 20:
            est.update((k - 10) * TICK_NS, [1.05, 1.97, 0.0])
    np.testing.assert_allclose(est.estimate_mm, [1.05, 1.97, 0.0], atol=2e-3)
    assert est.last_update_stamp_ns == (185 - 10) * TICK_NS  # k = 185 is the last k % 33 == 20


def test_residual_normal_component_is_ignored():
    est = BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1))
    est.predict(0, [0.0, 0.0, 0.0])
    est.update(0, [0.02, 0.0, 0.5])  # 0.5 mm along the normal: triangulation depth noise, not bias
    assert abs(est.estimate_mm[2]) < 1e-12
    assert est.estimate_mm[0] == pytest.approx(0.02, abs=1e-3)


def test_frames_outside_history_or_out_of_order_are_rejected():
    est = BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1), history_s=0.1)
    for k in range(300):
        est.predict(k * TICK_NS, [0.0, 0.0, 0.0])
    assert not est.update(50 * TICK_NS, [0.01, 0, 0])  # older than the 100 ms kept
    assert est.update(290 * TICK_NS, [0.01, 0, 0])
    assert not est.update(280 * TICK_NS, [0.01, 0, 0])  # older than the last one used
    assert est.n_rejected == 2


def test_gate_rejects_an_outlier_then_relearns_a_real_jump():
    est = BeamEstimator(1e-4, 1e-4, normal=(0, 0, 1), gate_chi2=16.0, gate_resets_after=3)
    k = 0
    for _ in range(30):  # learn a zero bias
        est.predict(k * TICK_NS, [0.0, 0.0, 0.0])
        est.update(k * TICK_NS, [0.0, 0.0, 0.0])
        k += 33
    est.predict(k * TICK_NS, [0.0, 0.0, 0.0])
    assert not est.update(k * TICK_NS, [0.5, 0.0, 0.0])  # one wild frame: rejected
    assert abs(est.estimate_mm[0]) < 1e-3
    for _ in range(3):  # the bias really moved: after three in a row it is re-learnt
        k += 33
        est.predict(k * TICK_NS, [0.0, 0.0, 0.0])
        est.update(k * TICK_NS, [0.5, 0.0, 0.0])
    assert est.estimate_mm[0] == pytest.approx(0.5, abs=0.01)


def test_a_lagged_frame_is_compared_with_the_geometry_it_shows():
    """A frame showing the beam 6 ms before its stamp, on a beam moving 5 mm/s: compared with the
    geometry at its stamp it reads a 30 um false bias; with the image lag set, none."""
    import numpy as np
    from services.controller.kalman import BeamEstimator
    biases = {}
    for lag_ns in (0, 6_000_000):
        est = BeamEstimator(normal=[0.0, 0.0, 1.0])
        est.image_lag_ns = lag_ns
        for k in range(0, 200):                      # 1 kHz poses, beam moving along x
            est.predict(k * 1_000_000, np.array([5e-3 * k, 0.0, 0.0]))
        frame_ns = 150_000_000
        shown = np.array([5e-3 * (frame_ns - 6_000_000) / 1e6, 0.0, 0.0])   # where the beam was 6 ms before
        assert est.update(frame_ns, shown)
        biases[lag_ns] = float(np.linalg.norm(est.bias_mm(frame_ns)) * 1e3)
    assert biases[0] > 25.0 and biases[6_000_000] < 0.5, biases
