"""The realistic rig's effects, each against its switch (fast: no rendering loops, a few thousand ticks)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hardware_sim import World, load_sim_params
from hardware_sim.params import EFFECTS, fidelity_overrides
from hardware_sim.render import distort_points, distortion_map


def test_profiles_and_switches():
    ideal, real = load_sim_params("clamped", fidelity="ideal"), load_sim_params("clamped", fidelity="realistic")
    assert not any(getattr(ideal.realism, e).enabled for e in EFFECTS)
    assert all(getattr(real.realism, e).enabled for e in EFFECTS)
    part = load_sim_params("clamped", fidelity="realistic-bent_fibre-stewart")
    assert not part.realism.bent_fibre.enabled and not part.realism.stewart.enabled and part.realism.cockle.enabled
    # the ideal profile keeps the realistic values, switched off
    assert ideal.realism.stewart.max_speed_mm_s == real.realism.stewart.max_speed_mm_s
    with pytest.raises(ValueError, match="unknown effect"):
        fidelity_overrides("realistic-warp_drive")
    with pytest.raises(ValueError, match="profile"):
        fidelity_overrides("perfect")


def test_bent_fibre_emits_along_the_distal_tangent():
    ideal = World.from_scenario("clamped", seed=3, fidelity="ideal")
    real = World.from_scenario("clamped", seed=3, fidelity="realistic")
    assert np.allclose(ideal.tool.beam_axis, ideal.tool.axis)
    chord = real.tool.axis
    assert np.allclose(chord, ideal.tool.axis)            # the same probe, the same offset
    mount = math.acos(chord[2])                             # chord's angle from the mount axis
    bend = math.acos(float(np.clip(real.tool.beam_axis @ chord, -1, 1)))
    ratio = real.params.realism.bent_fibre.arc_ratio
    assert bend == pytest.approx(ratio * mount, rel=1e-6) and bend > math.radians(0.3)
    # the beam no longer meets the surface where the chord does: tens of micrometres at 3 mm
    t = real.truth()
    chord_dir = t.platform_R @ chord
    s = float((t.beam_hit_mm - t.tip_mm) @ t.beam_dir)
    off_um = np.linalg.norm(t.tip_mm + s * chord_dir - t.beam_hit_mm) * 1e3
    assert 20.0 < off_um < 120.0


def _asap_errors(fidelity, ticks=3000, overrides=None):
    w = World.from_scenario("clamped", seed=2, fidelity=fidelity, overrides=overrides)
    e, truth_p = [], []
    for _ in range(ticks):
        out = w.step()
        e.append(out.asap.platform_p_mm - w._p_p)
    return np.array(e) * 1e3


def test_asap_coloured_noise_field_error_and_latency():
    white = _asap_errors("ideal")
    col = _asap_errors("realistic-asap_field_error-asap_latency-stewart")
    lag1 = lambda x: float(np.corrcoef(x[1:, 0], x[:-1, 0])[0, 1])
    assert abs(lag1(white)) < 0.1
    assert lag1(col) == pytest.approx(math.exp(-1.0 / 5.0), abs=0.08)     # corr_time 5 ms at 1 kHz
    assert np.std(col[:, 0]) == pytest.approx(np.std(white[:, 0]), rel=0.25)  # the same RMS
    field = _asap_errors("realistic-asap_coloured_noise-asap_latency-stewart")
    bias = np.abs(field.mean(axis=0))
    assert bias.max() > 2.0 and bias.max() <= 15.0 + 1.0   # systematic, within its amplitude
    # latency: without noise, the sample is the pose latency_ms before
    quiet = {"asap": {"pos_noise_rms_um": 0.0, "rot_noise_rms_mrad": 0.0}}
    w = World.from_scenario("handheld", seed=2, fidelity="realistic-asap_field_error-stewart", overrides=quiet)
    past = []
    for _ in range(50):
        out = w.step()
        past.append(w._p_p.copy())
    assert np.allclose(out.asap.platform_p_mm, past[-3], atol=1e-12)   # 2 ms at 1 kHz


def _step_response(fidelity):
    w = World.from_scenario("clamped", seed=1, fidelity=fidelity)
    t = w.truth()
    goal = t.tip_mm + np.array([0.6, 0.0, 0.0])
    w.set_enabled(True)
    w.set_goal(goal, t.rcm_mm, w.tool.offset_mm)
    reached, vmax = None, 0.0
    for k in range(400):
        w.step()
        if getattr(w.manipulator, "Ldot", None) is not None:
            vmax = max(vmax, float(np.abs(w.manipulator.Ldot).max()))
        if reached is None and np.linalg.norm(w._tip - goal) < 0.02:
            reached = k + 1
    return reached, vmax, np.linalg.norm(w._tip - goal) * 1e3, w


def test_stewart_platform_limits_the_motion():
    t_ideal, _, _, _ = _step_response("ideal")
    t_real, vmax, final_um, w = _step_response("realistic-tool_flex")   # the goal is the rigid tip's
    s = w.params.realism.stewart
    assert vmax <= s.max_speed_mm_s + 1e-9 and vmax > 0.5 * s.max_speed_mm_s   # the speed limit binds
    assert t_real > 2 * t_ideal        # a 600 um move takes longer than on the 100 Hz loop
    assert final_um < 25.0             # ... and still arrives, to within the lever of the deadband
    m = w.manipulator
    assert np.all(np.abs(m.L - m.L0) <= 0.5 * s.stroke_mm + 1e-12)
    # the legs are the inverse kinematics of the pose they drive
    assert np.allclose(m.leg_lengths(m.p_rel, m.R_rel), m.L, atol=1e-9)


def test_distortion_map_and_points_agree():
    w = World.from_scenario("clamped", seed=1, fidelity="realistic")
    cam, p = w.cameras[0], w.params.realism.distortion
    m1, _ = distortion_map(cam, p, 0)
    corner = distort_points(cam, p, 0, np.array([[0.0, 0.0]]))[0]
    assert 3.0 < np.hypot(*(corner - [0.0, 0.0])) < 6.0        # barrel: pulled in by ~the corner shift
    centre = distort_points(cam, p, 0, cam.K[:2, 2][None])[0]
    assert np.allclose(centre, cam.K[:2, 2], atol=1e-6)
    uv = np.array([[120.0, 80.0], [700.0, 520.0]])
    d = distort_points(cam, p, 0, uv)
    xy = m1[np.round(d[:, 1]).astype(int), np.round(d[:, 0]).astype(int)].astype(float)
    assert np.allclose(xy, uv, atol=1.0)                        # the map sends them back (to the pixel)


def test_cockle_moves_the_beam_and_frames_drop():
    flat = World.from_scenario("clamped", seed=4, fidelity="ideal")
    cockled = World.from_scenario("clamped", seed=4, fidelity="realistic-bent_fibre")
    h = cockled.eye.height_mm(np.random.default_rng(0).uniform(-3, 3, (500, 2)))
    amp = cockled.params.realism.cockle.amplitude_um * 1e-3
    assert np.abs(h).max() <= amp + 1e-12 and np.abs(h).max() > 0.3 * amp
    assert np.all(flat.eye.height_mm(np.zeros((3, 2))) == 0.0)
    X = cockled.eye.intersect(flat.truth().tip_mm, flat.truth().beam_dir, 0.0)[1]
    assert X[2] == pytest.approx(float(cockled.eye.height_mm(X[:2])), abs=1e-9)   # on the cockled surface
    w = World.from_scenario("clamped", seed=4, fidelity="realistic", overrides={"realism": {"frame_timing": {"drop_probability": 0.3}}})
    due = sum(w.step().frame_due for _ in range(2000))
    assert w.frames_dropped > 5 and due + w.frames_dropped in (60, 61) and w.frame_index == due


def test_laser_trigger_latency_offset_and_spot_sizes():
    w = World.from_scenario("clamped", seed=5, fidelity="realistic")
    w.set_laser_armed(True)
    w.step()
    bid = w.request_fire()
    starts = []
    for k in range(10):
        out = w.step()
        if out.laser_events:
            starts.append(k + 1)
    assert starts == [1 + 3]      # 3 ms trigger latency at 1 kHz, applied from the next tick
    b = w.truth().burns[0]
    t = w.truth()
    aim_um = np.linalg.norm(b.center_mm - t.beam_hit_mm) * 1e3
    assert 10.0 < aim_um < 45.0   # the treatment beam runs ~25 um beside the aiming beam
    shapes = [w.laser.next_spot_shape() for _ in range(200)]
    d = np.array([s[0] for s in shapes])
    assert 0.05 < d.std() / d.mean() < 0.15 and all(1.0 <= s[1] <= 1.1 for s in shapes)
    assert bid == b.burn_id


def _fire_while_moving(fidelity: str):
    """A clamped world told to move its tip 0.4 mm sideways, fired as it starts: the burn, and the beam's
    hits over the pulse."""
    w = World.from_scenario("clamped", seed=5, fidelity=fidelity)
    w.set_enabled(True)
    for _ in range(50):
        w.step()
    t = w.truth()
    w.set_goal(t.tip_mm + np.array([0.4, 0.0, 0.0]), t.rcm_mm)
    w.set_laser_armed(True)
    w.request_fire()
    hits, start = [], None
    for _ in range(60):
        out = w.step()
        if out.laser_events:
            start = out.stamp_ns
        if start is not None and out.stamp_ns < start + w.laser.pulse_ns:
            hits.append(w.truth().beam_hit_mm)
    return w.truth().burns[0], np.asarray(hits)


def test_burn_smear_centres_the_burn_on_the_pulses_path():
    smeared, hits = _fire_while_moving("realistic")
    still, hits_off = _fire_while_moving("realistic-burn_smear")
    np.testing.assert_allclose(hits, hits_off)          # the switch changes the burn, not the motion
    path_um = np.linalg.norm(hits[-1] - hits[0]) * 1e3
    assert path_um > 30.0                                # the beam did move during the pulse
    offset = still.center_mm - hits[0]                   # the treatment beam beside the aiming beam at the start
    # off: the burn is where the pulse started; on: at the path's mean (same offset beside it)
    assert np.linalg.norm(smeared.center_mm - (hits.mean(axis=0) + offset)) * 1e3 < 0.2 * path_um
    assert np.linalg.norm(smeared.center_mm - still.center_mm) * 1e3 > 0.3 * path_um


def test_late_frames_keep_their_stamp_and_are_announced_when_handed_over():
    from services.device.driver import Result, make_driver
    d = make_driver("sim")
    assert d.configure({"scenario": "clamped", "seed": 2}) is Result.OK
    assert d.activate() is Result.OK
    assert d.reset("clamped", 2, "realistic") is Result.OK
    assert d.world._late_p == pytest.approx(0.02)
    d.world._late_p = 1.0                       # every frame late, for the test
    sent = []                                   # (trigger stamp, hand-over stamp, seq)
    for _ in range(400):
        r = d.read(1_000_000)
        pose = r.poses[-1]
        for left, right in r.frames:
            assert left.stamp_ns == right.stamp_ns < pose.stamp_ns
            assert (pose.frame_seq, pose.frame_stamp_ns) == (left.seq, left.stamp_ns)   # announced on hand-over
            sent.append((left.stamp_ns, pose.stamp_ns, left.seq))
    late_ms = np.array([(h - t) / 1e6 for t, h, _ in sent])
    assert len(sent) >= 10 and late_ms.min() >= 1 and late_ms.max() <= 30 and late_ms.std() > 3
    assert [s for *_, s in sent] == sorted(s for *_, s in sent)                      # in order
    d.finalize()


def test_the_manipulator_closes_its_loop_on_what_asap_measures():
    """With the tracker's field error on, a held goal is reached in ASAP coordinates (the measured tip
    settles on it) and the true tip sits off it by the field error: the Micron servoes on ASAP."""
    from scipy.spatial.transform import Rotation
    others = [e for e in EFFECTS if e != "asap_field_error"]
    w = World.from_scenario("clamped", seed=4, fidelity="-".join(["realistic"] + others))
    w.set_enabled(True)
    w.step()
    t = w.truth()
    goal = t.tip_mm + np.array([0.3, -0.2, 0.1])
    w.set_goal(goal, t.rcm_mm, w.tool.offset_mm)     # the true offset: the goal is the tip's own
    measured, true = [], []
    for k in range(600):
        out = w.step()
        if k >= 400:
            a = out.asap
            measured.append(a.platform_p_mm + Rotation.from_quat(a.platform_q_xyzw).as_matrix() @ w.tool.offset_mm)
            true.append(w.truth().tip_mm)
    field_um = np.linalg.norm(w.asap.field_error_mm(w.truth().platform_p_mm)) * 1e3
    assert field_um > 5.0                                           # the effect is there to see
    assert np.linalg.norm(np.mean(measured, axis=0) - goal) * 1e3 < 0.3 * field_um
    assert abs(np.linalg.norm(np.mean(true, axis=0) - goal) * 1e3 - field_um) < 0.3 * field_um


def test_the_burns_truth_leaves_the_driver_once_its_smear_is_complete():
    from services.device.driver import Result, make_driver
    d = make_driver("sim")
    assert d.configure({"scenario": "clamped", "seed": 5}) is Result.OK and d.activate() is Result.OK
    assert d.reset("clamped", 5, "realistic") is Result.OK
    w = d.world
    w.set_enabled(True)
    w.set_goal(w.truth().tip_mm + np.array([0.4, 0.0, 0.0]), w.truth().rcm_mm)
    w.set_laser_armed(True)
    w.request_fire()
    sent = []
    for _ in range(60):
        r = d.read(1_000_000)
        sent += [msg for rel, msg in r.truth if rel == "burn"]
    assert len(sent) == 1
    final = w.truth().burns[0]
    np.testing.assert_allclose(sent[0].center_mm, final.center_mm)     # the smeared centre, not the start
    assert sent[0].stamp_ns == final.stamp_ns


def test_tool_flex_sags_the_tip_and_turns_the_beam_under_the_probes_weight():
    bent = World.from_scenario("clamped", seed=2, fidelity="realistic")
    rigid = World.from_scenario("clamped", seed=2, fidelity="realistic-tool_flex")
    flex = bent._flex
    axis = bent._R_p @ bent.tool.axis
    g_across = np.array([0.0, 0.0, -9810.0]) - (-9810.0 * axis[2]) * axis
    sag_mm = bent.truth().tip_mm - rigid.truth().tip_mm
    # the cantilever's q L^4 / 8EI, straight down across the probe (25 deg from vertical: ~20 um)
    np.testing.assert_allclose(sag_mm, flex.tip_per_acc_mm * g_across, atol=1e-9)
    assert 15.0 < np.linalg.norm(sag_mm) * 1e3 < 30.0 and sag_mm[2] < 0
    turn = np.linalg.norm(np.cross(bent.truth().beam_dir, rigid.truth().beam_dir))
    assert turn == pytest.approx(flex.slope_per_acc * np.linalg.norm(g_across), rel=1e-3)


def test_tool_flex_bends_against_the_mounts_acceleration():
    from hardware_sim.params import ToolFlexParams
    from hardware_sim.tool import ToolFlex
    f = ToolFlex(ToolFlexParams(True, 111.0, 0.00055, 83.0), 54.0, 1e-3)
    axis = np.array([0.0, 0.0, -1.0])                  # a vertical probe: its weight is axial, no sag
    f.step(np.zeros(3))
    assert np.linalg.norm(f.bend(axis, axis)[0]) < 1e-12
    acc_mm_s2, dt = 2000.0, 1e-3                        # the platform's acceleration limit, along x
    for k in range(1, 200):
        f.step(np.array([0.5 * acc_mm_s2 * (k * dt) ** 2, 0.0, 0.0]))
    bend_mm, beam = f.bend(axis, axis)
    # the probe lags behind the accelerating mount: bent toward -x by q L^4 / 8EI of that load
    assert bend_mm[0] == pytest.approx(-f.tip_per_acc_mm * acc_mm_s2, rel=1e-3)
    assert 5.0 < -bend_mm[0] * 1e3 < 20.0 and beam[0] < 0
