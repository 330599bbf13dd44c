"""Micron: pose solve, ~100 Hz tracking, hand rejection, workspace cylinder, neutral when off."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hardware_sim import World


def _workspace_coords(w: World, tip_mm: np.ndarray) -> tuple[float, float]:
    """(axial, radial) mm of a world tip relative to the handle's neutral tip, in the handle frame."""
    tr = w.truth()
    m = w.manipulator
    tip_h = tr.handle_R.T @ (tip_mm - tr.handle_p_mm)
    d = tip_h - m.workspace.centre
    ax = float(d @ m.workspace.axis)
    return ax, float(np.linalg.norm(d - ax * m.workspace.axis))


def test_tracks_slow_sinusoid_within_20um(clamped: World, goal_for):
    """FIGURES: sinusoid tracking under 20 um (Yang 2015); the offset here is the true one."""
    w = clamped
    off = w.truth().tip_offset_mm
    w.set_enabled(True)
    base = goal_for(w, w.aim_point_mm)
    lateral = np.cross(w.neutral_beam_dir, [0.0, 0.0, 1.0])
    lateral /= np.linalg.norm(lateral)
    errs = []
    for n in range(1, 4001):
        t = n * 1e-3
        goal = base + 1.0 * math.sin(2 * math.pi * 0.5 * t) * lateral
        w.set_goal(goal, w.rcm_mm, off)
        w.step()
        if t > 0.3:
            errs.append(np.linalg.norm(w.truth().tip_mm - goal) if n % 10 == 0 else 0.0)
    assert max(errs) * 1e3 < 20.0
    assert max(errs) * 1e3 > 0.5  # a finite bandwidth does lag


def test_unknown_bend_misplaces_tip_with_nominal_offset(clamped: World, goal_for):
    """Commanding with the nominal [0, 0, 54] offset leaves the tip ~0.7 mm off: calibration matters."""
    w = clamped
    w.set_enabled(True)
    goal = goal_for(w, w.aim_point_mm + [0.3, 0.0, 0.0])
    w.set_goal(goal, w.rcm_mm, w.tool.nominal_offset_mm)
    w.run(200)
    err = np.linalg.norm(w.truth().tip_mm - goal)
    assert 0.5 < err < 1.0
    w.set_goal(goal, w.rcm_mm, w.truth().tip_offset_mm)
    w.run(200)
    tr = w.truth()
    assert np.linalg.norm(tr.tip_mm - goal) < 1e-6
    # the probe axis passes through the RCM
    a = tr.beam_dir
    v = w.rcm_mm - tr.tip_mm
    assert np.linalg.norm(v - (v @ a) * a) < 1e-6


def test_step_response_bandwidth(clamped: World, goal_for):
    """A 0.1 mm step settles in ~5 ms (second order at ~100 Hz)."""
    w = clamped
    off = w.truth().tip_offset_mm
    w.set_enabled(True)
    g0 = goal_for(w, w.aim_point_mm)
    w.set_goal(g0, w.rcm_mm, off)
    w.run(100)
    g1 = g0 + np.array([0.1, 0.0, 0.0])
    w.set_goal(g1, w.rcm_mm, off)
    x = []
    for _ in range(30):
        w.step()
        x.append((w.truth().tip_mm - g0) @ np.array([1.0, 0, 0]) / 0.1)
    x = np.array(x)
    t_rise = np.argmax(x > 0.9) + 1  # ms
    assert 2 <= t_rise <= 6, x
    assert x.max() < 1.08  # about 4 % overshoot at zeta 0.707


def test_rejects_hand_tremor(goal_for):
    """With the servo on, the tip holds its world goal while the handle trembles underneath."""
    w = World.from_scenario("handheld", seed=4)
    off = w.truth().tip_offset_mm
    goal = goal_for(w, w.aim_point_mm)
    handle, tip = [], []
    w.set_enabled(True)
    w.set_goal(goal, w.rcm_mm, off)
    for n in range(3000):
        w.step()
        if n > 200 and n % 5 == 0:
            tr = w.truth()
            handle.append(tr.handle_p_mm)
            tip.append(tr.tip_mm - goal)
    handle, tip = np.array(handle), np.array(tip)
    hand_rms = np.sqrt(((handle - handle.mean(axis=0)) ** 2).sum(axis=1).mean())
    tip_rms = np.sqrt((tip ** 2).sum(axis=1).mean())
    assert hand_rms > 0.1
    assert tip_rms < 0.25 * hand_rms and tip_rms < 0.04


@pytest.mark.parametrize("direction", ["radial", "axial", "inside"])
def test_workspace_saturation(clamped: World, direction):
    w = clamped
    off = w.truth().tip_offset_mm
    T0 = w.neutral_tip_mm
    ax = w.neutral_beam_dir
    lat = np.cross(ax, [0.0, 0.0, 1.0])
    lat /= np.linalg.norm(lat)
    goal = {"radial": T0 + 5.0 * lat, "axial": T0 - 5.0 * ax, "inside": T0 + 1.0 * lat}[direction]
    rcm = goal - 20.0 * ax if direction != "inside" else w.rcm_mm  # keep the axis direction for a clean test
    w.set_enabled(True)
    w.set_goal(goal, rcm, off)
    sat = [w.step().saturated for _ in range(300)]
    axial, radial = _workspace_coords(w, w.truth().tip_mm)
    if direction == "radial":
        assert all(sat[1:]) and w.truth().workspace_saturated
        assert radial == pytest.approx(2.0, abs=1e-6) and abs(axial) < 0.05
    elif direction == "axial":
        assert all(sat[1:])
        assert abs(axial) == pytest.approx(2.0, abs=1e-6) and radial < 0.05
    else:
        assert not any(sat)
        assert radial == pytest.approx(1.0, abs=0.02)


def test_disabled_returns_to_neutral(clamped: World, goal_for):
    w = clamped
    neutral = w.truth()
    w.set_enabled(True)
    w.set_goal(goal_for(w, w.aim_point_mm + [0.8, 0.4, 0.0]), w.rcm_mm, w.tool.nominal_offset_mm)
    w.run(200)
    assert np.linalg.norm(w.truth().tip_mm - neutral.tip_mm) > 0.5
    w.set_enabled(False)
    w.run(200)
    tr = w.truth()
    assert np.allclose(tr.tip_mm, neutral.tip_mm, atol=1e-9)
    assert np.allclose(tr.platform_R, neutral.platform_R, atol=1e-12)


def test_a_locked_manipulator_ignores_goals(goal_for):
    w = World.from_scenario("manual", seed=1, overrides={"manipulator": {"locked": True}})
    t0 = w.truth().tip_mm
    w.set_enabled(True)
    w.set_goal(goal_for(w, w.aim_point_mm + [1.0, 0.0, 0.0]), w.rcm_mm, w.tool.nominal_offset_mm)
    w.run(300)
    tr = w.truth()
    # the tip moves only with the handle (tremor), never by the goal
    assert np.linalg.norm(tr.tip_mm - t0) < 0.5
    assert np.allclose(tr.handle_R.T @ tr.platform_R, np.eye(3), atol=1e-12)
