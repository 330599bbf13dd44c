"""The toy closed loop (no simulator): the 32-target ring burnt at 20, 50 and 100 µm thresholds, with and
without a disturbance, in manual mode, and on a moving eye with tracking."""
import numpy as np
import pytest

from services.controller import interlock as il
from toy_loop import ToyConfig, burn_errors_um, make_treat_loop

MS = 1_000_000


def run_ring(threshold_um, toy=None, config=None, max_s=60.0, **kw):
    ctrl, loop, targets = make_treat_loop(threshold_um, toy=toy, config=config, **kw)
    loop.run(max_s)
    errs = burn_errors_um(loop, targets)
    s = ctrl.state()
    return {
        "ctrl": ctrl, "loop": loop, "errs": errs, "done": ctrl.program_done, "burns": s.burns_done,
        "planned": s.burns_planned, "time_s": None if loop.last_event_ns is None else loop.last_event_ns * 1e-9,
        "disarms": s.disarm_count, "refusals": {k: v for k, v in s.refusal_counts.items() if v},
    }


def _line(label, thr, r):
    e = r["errs"]
    stats = f"mean {e.mean():5.1f} std {e.std():5.1f} max {e.max():5.1f} um" if len(e) else "no burns"
    t = f"{r['time_s']:6.2f} s" if r["time_s"] is not None else "   -   "
    return (f"{label:10s} {thr:5.0f} um: {r['burns']}/{r['planned']} burnt, {stats}, time {t}, "
            f"disarms {r['disarms']}, refusals {r['refusals']}")


@pytest.fixture(scope="module")
def clamped():
    return {thr: run_ring(thr) for thr in (20, 50, 100)}


@pytest.fixture(scope="module")
def handheld():
    # residual hand tremor reaching the platform after the manipulator's rejection: 50 µm RMS, 8-12 Hz
    return {thr: run_ring(thr, toy=ToyConfig(seed=1, tremor_rms_mm=0.05)) for thr in (20, 50, 100)}


def test_clamped_ring_all_burnt_well_under_threshold(clamped):
    print()
    for thr, r in clamped.items():
        print(_line("clamped", thr, r))
    for thr, r in clamped.items():
        assert r["done"] and r["burns"] == 32 and len(r["errs"]) == 32
        assert r["errs"].mean() < thr / 2
        assert r["errs"].max() < thr
    # a tighter threshold costs time
    assert clamped[20]["time_s"] > clamped[100]["time_s"]


def test_eq12_alone_would_miss(clamped):
    """The calibration residual makes geometry alone miss by ~100 µm: the bias the filter learnt."""
    bias_um = clamped[50]["ctrl"].state().bias_um
    print(f"\nlearnt vision-geometry bias {bias_um:.0f} um")
    assert bias_um > 80


def test_handheld_tremor_disarms_and_costs_time_at_tight_thresholds(handheld):
    print()
    for thr, r in handheld.items():
        print(_line("handheld", thr, r))
    for thr, r in handheld.items():
        assert r["done"] and r["burns"] == 32
        # under tremor a 20 um threshold lands about half of it: means 7.8-10.9 um over toy seeds
        # 1-6 (7.3-10.4 with the old toy ring, centre + 5 + 10 + 16), so half is no bound to hold
        assert r["errs"].mean() < 0.6 * thr
    # tremor pushes the error back over a tight threshold before a frame confirms: re-arming costs time
    assert handheld[20]["disarms"] > 2 * handheld[100]["disarms"]
    assert handheld[20]["time_s"] > handheld[100]["time_s"]
    assert handheld[20]["time_s"] > handheld[50]["time_s"]


def test_incremental_servo_rejects_a_constant_push_where_the_literal_eq13_cannot():
    """A 100 µm push on the platform: from the last goal the servo integrates it away; from the measured
    tip (paper-literal) it leaves e = push/kp and never gets under 50 µm."""
    push = ToyConfig(seed=2, push_mm=(0.1, 0.0, 0.0))
    inc = run_ring(50.0, toy=push, n_targets=4, max_s=3.0)
    lit = run_ring(50.0, toy=push, config={"pd_base": "tip", "kz": 1.0}, n_targets=4, max_s=3.0)
    print("\n" + _line("incremental", 50, inc) + "\n" + _line("literal", 50, lit))
    assert inc["burns"] == 4 and inc["errs"].mean() < 25
    assert lit["burns"] == 0


def test_literal_eq13_works_without_disturbance():
    r = run_ring(50.0, toy=ToyConfig(seed=2), config={"pd_base": "tip", "kz": 1.0}, n_targets=8, max_s=5.0)
    assert r["burns"] == 8 and r["errs"].mean() < 25


def test_nominal_offset_calibration_still_converges():
    """Uncalibrated (nominal 54 mm straight) tool: eq. 12 misses by ~700 µm; vision servo fixes it."""
    r = run_ring(50.0, toy=ToyConfig(seed=3, calibrated_offset_mm=(0.0, 0.0, 54.0)), n_targets=8, max_s=6.0)
    bias_um = r["ctrl"].state().bias_um
    print(f"\nnominal offset: bias {bias_um:.0f} um, " + _line("nominal", 50, r))
    assert bias_um > 500
    assert r["burns"] == 8 and r["errs"].mean() < 25


def test_manual_mode_fires_at_the_fixed_rate_and_skips_refused_shots():
    toy = ToyConfig(seed=4, tremor_rms_mm=0.05)
    ctrl, loop, targets = make_treat_loop(50.0, mode="manual", rate_hz=1.0, toy=toy, n_targets=5, enable=False)
    loop.hooks.append(lambda lp, t: lp.ctrl.set_operator_enable(t >= 2500 * MS))
    loop.run(10.0)
    s = ctrl.state()
    stamps = [b[0] for b in loop.burns]
    print(f"\nmanual 1 Hz: shots at {[t / 1e9 for t in stamps]} s, errors "
          f"{np.round(burn_errors_um(loop, targets), 1).tolist()} um")
    assert ctrl.program_done and s.burns_done == 5
    assert s.refusal_counts[il.OPERATOR_ENABLE_RELEASED] == 2  # the shots due at 1 s and 2 s
    assert stamps == [k * 1000 * MS for k in range(3, 8)]  # target k at the k-th shot, 1 s apart
    assert [b[1] for b in loop.burns] == list(range(5))


def _eye_motion(t_ns):
    """The eye turns about its centre 12.5 mm below the patch (2° at 0.2 Hz) and drifts 0.2 mm: an
    assumption (no published figure for eye motion during surgery)."""
    t = t_ns * 1e-9
    th = np.deg2rad(2.0) * np.sin(2 * np.pi * 0.2 * t)
    c, s = np.cos(th), np.sin(th)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    centre = np.array([0.0, 0.0, -12.5])
    T = np.eye(4)
    T[:3, :3] = Ry
    T[:3, 3] = centre - Ry @ centre + np.array([0.0, 0.2, 0.0]) * min(t / 5.0, 1.0)
    return T


def _moving_eye(tracking):
    ctrl, loop, targets = make_treat_loop(100.0, toy=ToyConfig(seed=5), tracking=tracking, n_targets=16)
    loop.eye_T_fn = _eye_motion
    if tracking:  # the tracker publishes at 30 Hz, one frame late
        loop.hooks.append(lambda lp, t: lp.ctrl.on_tracker(t, _eye_motion(t - 33 * MS), True)
                          if t % (33 * MS) == 0 else None)
    loop.run(15.0)
    return ctrl, burn_errors_um(loop, targets)


def test_tracking_follows_a_moving_eye():
    ctrl_t, e_t = _moving_eye(True)
    ctrl_u, e_u = _moving_eye(False)
    print(f"\nmoving eye, 100 um threshold: tracked mean {e_t.mean():.1f} max {e_t.max():.1f} um; "
          f"untracked mean {e_u.mean():.1f} max {e_u.max():.1f} um")
    assert ctrl_t.program_done and len(e_t) == 16
    assert e_t.mean() < 50
    assert e_u.mean() > 2 * e_t.mean()
