"""The aim-point servo (pd_base "aim", configs/controller.yaml's law) against small plant models in the test.

A motor-driven platform (toy_loop's rate-limited plant: a 40 Hz loop, the tip capped at 6 mm/s and
1000 mm/s^2, ASAP three ticks late; the test's own numbers, not the simulator's) is where the
incremental eq. 13+15 (kp 0.2 per tick, set on a 100 Hz linear loop) limit-cycles: its goal outruns the
plant, overshoots and swings. The aim servo commands eq. 12 at the target plus a learnt correction, so
the plant slews to each target at its own speed and the correction winds nothing up in the move.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml

from services.controller.servo import AimServo, Plane, goal_from_target
from test_closed_loop import _line, run_ring
from toy_loop import ToyConfig

CONFIG = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "controller.yaml").read_text())["controller"]
PLATFORM = dict(bandwidth_hz=40.0, max_speed_mm_s=6.0, max_accel_mm_s2=1000.0, pose_latency_ticks=3)


def test_the_deployed_config_is_the_aim_servo():
    assert CONFIG["pd_base"] == "aim"


@pytest.fixture(scope="module")
def platform():
    still = ToyConfig(seed=1, **PLATFORM)
    shaky = ToyConfig(seed=1, tremor_rms_mm=0.02, **PLATFORM)
    return {"goal still": run_ring(100.0, toy=still, config={}, max_s=10.0),
            "aim still": run_ring(100.0, toy=still, config=CONFIG, max_s=10.0),
            "goal tremor": run_ring(100.0, toy=shaky, config={}, max_s=10.0),
            "aim tremor": run_ring(100.0, toy=shaky, config=CONFIG, max_s=10.0)}


def test_incremental_law_limit_cycles_on_a_rate_limited_platform(platform):
    print()
    for k in ("goal still", "goal tremor"):
        print(_line(k, 100, platform[k]))
    # seen: 2/32 (mean 90 um) still, 15/32 (mean 67 um) with 20 um of tremor, in 10 s
    for k in ("goal still", "goal tremor"):
        assert platform[k]["burns"] < 24


def test_aim_servo_burns_the_ring_on_a_rate_limited_platform(platform):
    print()
    for k in ("aim still", "aim tremor"):
        print(_line(k, 100, platform[k]))
    for k in ("aim still", "aim tremor"):
        r = platform[k]
        assert r["done"] and r["burns"] == 32
        assert r["errs"].max() < 60.0 and r["errs"].mean() < 30.0   # seen: 8 / 15 still, 18 / 37 tremor
        assert r["time_s"] < 6.0                                      # seen: 4.45 s


@pytest.mark.parametrize("threshold_um", [50.0, 100.0])
def test_aim_servo_on_the_100_hz_toy(threshold_um):
    r = run_ring(threshold_um, config=CONFIG, max_s=20.0)
    print("\n" + _line("aim 100 Hz", threshold_um, r))
    assert r["done"] and r["burns"] == 32
    assert r["errs"].max() < threshold_um and r["errs"].mean() < threshold_um / 2


def test_aim_servo_rejects_a_constant_push():
    """100 um pushing the platform off the goal: the plant model does not foresee it, so it stays in
    the error the correction integrates."""
    r = run_ring(50.0, toy=ToyConfig(seed=2, push_mm=(0.1, 0.0, 0.0)), config=CONFIG, n_targets=4, max_s=3.0)
    print("\n" + _line("aim push", 50, r))
    assert r["burns"] == 4 and r["errs"].mean() < 25


def test_aim_servo_learns_a_nominal_offset_miss():
    """An uncalibrated (nominal, straight) tool: eq. 12 misses by ~700 um; the correction learns it."""
    r = run_ring(50.0, toy=ToyConfig(seed=3, calibrated_offset_mm=(0.0, 0.0, 54.0)), config=CONFIG, n_targets=8,
                 max_s=6.0)
    print("\n" + _line("aim nominal", 50, r))
    assert r["burns"] == 8 and r["errs"].mean() < 25


def _servo():
    return AimServo(CONFIG["ki_aim"], CONFIG["kz_aim"], CONFIG["plant_tau_s"], 10.0, 0.1)


def test_a_move_the_plant_is_making_winds_up_no_correction():
    """A 1 mm step to a new target with the tip still at the old one: the error is ~1 mm, but all of
    it is the move the plant has yet to make, so c stays put (a plain integrator of e would add 0.03 mm
    a tick)."""
    plane = Plane.make((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    rcm = np.array([0.0, 0.0, 20.0])
    old, new = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    s = _servo()
    tip_old, _ = goal_from_target(old, rcm, 3.0)
    t = 0
    for _ in range(50):     # settled on the old target, beam on it
        s.update(t, old, rcm, 3.0, plane, tip_old, old, 3.0)
        s.commanded(s.goal(old, rcm, 3.0))
        t += 1_000_000
    c0 = s.c_mm.copy()
    for _ in range(20):     # the new target: the tip has not moved yet (the plant's lag, latency)
        s.update(t, new, rcm, 3.0, plane, tip_old, old, 3.0)
        s.commanded(s.goal(new, rcm, 3.0))
        t += 1_000_000
    assert np.linalg.norm(s.c_mm - c0) < 1e-3          # under 1 um in 20 ticks


def test_a_miss_the_plant_has_settled_on_is_learnt():
    """The tip sits on the goal and the beam lands 80 um off the target: c moves the aim by that."""
    plane = Plane.make((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    rcm = np.array([0.0, 0.0, 20.0])
    target = np.zeros(3)
    miss = np.array([0.08, 0.0, 0.0])
    s = _servo()
    t = 0
    for _ in range(400):
        g = s.goal(target, rcm, 3.0)
        beam = g + 3.0 * (g - rcm) / np.linalg.norm(g - rcm) + miss     # the plant holds the goal exactly
        s.update(t, target, rcm, 3.0, plane, g, beam, 3.0)
        s.commanded(g)
        t += 1_000_000
    g = s.goal(target, rcm, 3.0)
    beam = g + 3.0 * (g - rcm) / np.linalg.norm(g - rcm) + miss
    assert np.linalg.norm(plane.in_plane(beam - target)) < 0.005       # within 5 um of the target
    with pytest.raises(ValueError):
        AimServo(1.5, 0.0, 0.005, 10.0, 0.1)
