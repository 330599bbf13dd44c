"""The Controller: programs, goal modes, the interlock conditions one at a time in a closed loop."""
import numpy as np
import pytest

from services.controller import interlock as il
from services.controller.config import DEFAULT_CONFIG
from services.controller.core import Controller
from services.controller.programs import Hold, Trajectory, Treat
from services.controller.servo import Plane, goal_from_target
from toy_loop import R0, ToyConfig, make_treat_loop, pose_from_goal, ring_pattern

MS = 1_000_000


def test_config_defaults_and_unknown_keys():
    c = Controller()
    assert c.config == DEFAULT_CONFIG
    assert Controller({"kp": 0.1}).config["kp"] == 0.1
    with pytest.raises(ValueError, match="unknown controller config key"):
        Controller({"kP": 0.1})
    with pytest.raises(ValueError):
        Controller({"pd_base": "target"})


def test_idle_commands_nothing():
    c = Controller()
    out = c.on_pose(0, [0, 0, 57], R0)
    assert out.goal is None and out.fire is None
    assert c.state().program == "none"


def test_hold_program():
    c = Controller()
    c.start_program(Hold(tip_mm=(1, 2, 3), rcm_mm=(0, 0, 20)), 0)
    p, R = pose_from_goal([1.5, 2, 3], [0, 0, 20], c.offset_mm)
    out = c.on_pose(1 * MS, p, R)
    np.testing.assert_allclose(out.goal.tip_mm, [1, 2, 3])
    np.testing.assert_allclose(out.goal.rcm_mm, [0, 0, 20])
    np.testing.assert_allclose(out.goal.offset_mm, [0, 0, 54])
    assert out.goal.mode == "hold" and not c.program_done
    p, R = pose_from_goal([1.01, 2, 3], [0, 0, 20], c.offset_mm)
    c.on_pose(2 * MS, p, R)
    assert c.program_done  # within hold_reached_mm


def test_trajectory_interpolates_in_time_from_program_start():
    c = Controller()
    wps = [(0.0, (0, 0, 3), (0, 0, 20)), (1.0, (2, 0, 3), (0, 0, 20)), (2.0, (2, 2, 3), (1, 0, 20))]
    c.start_program(Trajectory(waypoints=wps), 5_000 * MS)
    p, R = pose_from_goal([0, 0, 3], [0, 0, 20], c.offset_mm)
    out = c.on_pose(5_500 * MS, p, R)
    np.testing.assert_allclose(out.goal.tip_mm, [1, 0, 3])
    assert out.goal.mode == "trajectory" and c.progress == pytest.approx(0.25) and not c.program_done
    out = c.on_pose(6_750 * MS, p, R)
    np.testing.assert_allclose(out.goal.tip_mm, [2, 1.5, 3])
    np.testing.assert_allclose(out.goal.rcm_mm, [0.75, 0, 20])
    out = c.on_pose(7_100 * MS, p, R)
    np.testing.assert_allclose(out.goal.tip_mm, [2, 2, 3])
    assert c.program_done and c.progress == 1.0
    with pytest.raises(ValueError):
        c.start_program(Trajectory(waypoints=[(1.0, (0, 0, 3), (0, 0, 20)), (1.0, (1, 0, 3), (0, 0, 20))]), 0)


def _treat_controller(**treat_kw):
    c = Controller()
    plane = Plane.make((0, 0, 1), (0, 0, 0))
    c.set_plane(plane.normal, plane.point_mm)
    targets = ring_pattern(plane)[:3]
    kw = dict(targets_mm=targets, target_ids=(10, 11, 12), threshold_um=50.0, d_lim_mm=3.0, rcm_mm=(-6, 0, 20))
    kw.update(treat_kw)
    c.start_program(Treat(**kw), 0)
    return c, targets


def test_eq12_until_the_beam_is_seen_then_servo_then_eq12_on_saturation():
    c, targets = _treat_controller()
    goal12, _ = goal_from_target(targets[0], (-6, 0, 20), 3.0)
    p, R = pose_from_goal(goal12, (-6, 0, 20), c.offset_mm)
    out = c.on_pose(0, p, R)
    assert out.goal.mode == "eq12"
    np.testing.assert_allclose(out.goal.tip_mm, goal12)
    beam = c.estimator.estimate_mm
    c.on_vision(0, True, beam + [0.08, 0, 0], None, None)  # vision sees the beam 80 µm off
    out = c.on_pose(1 * MS, p, R)
    assert out.goal.mode == "servo"
    assert out.goal.tip_mm[0] < goal12[0]  # steers the beam back towards the target
    assert c.state().beam_error_um == pytest.approx(80.0, abs=2.0)
    c.on_vision(33 * MS, False, None, "saturated", None)
    out = c.on_pose(34 * MS, p, R)
    assert out.goal.mode == "eq12"
    np.testing.assert_allclose(out.goal.tip_mm, goal12)


def test_treat_validation():
    with pytest.raises(ValueError, match="unique"):
        _treat_controller(target_ids=(1, 1, 2))
    with pytest.raises(ValueError, match="rcm_mm"):
        _treat_controller(rcm_mm=None)
    with pytest.raises(ValueError, match="mode"):
        _treat_controller(mode="semi")
    with pytest.raises(ValueError, match="set_plane"):
        Controller().start_program(Treat(np.zeros((1, 3)), (0,), rcm_mm=(0, 0, 20)), 0)


def test_state_for_publishing():
    c, _ = _treat_controller()
    s = c.state()
    assert s.program == "treat" and s.target_index == 0 and s.target_id == 10
    assert s.burns_done == 0 and s.burns_planned == 3 and not s.armed
    assert set(s.refusal_counts) == set(il.REASONS)


# --- every reachable interlock condition, one at a time, in the toy closed loop ---------------------
def _tracker_hook(state):
    def hook(loop, t):
        if t % (33 * MS) == 0:
            loop.ctrl.on_tracker(t, np.eye(4), state["healthy"])
    return hook


CONDITIONS = {
    # reason: (apply(loop, ctrl, st), release(loop, ctrl, st))
    il.VISION_STALE: (lambda lp, c, st: setattr(lp, "vision_enabled", False),
                      lambda lp, c, st: setattr(lp, "vision_enabled", True)),
    il.BEAM_INVALID: (lambda lp, c, st: setattr(lp, "force_invalid", True),
                      lambda lp, c, st: setattr(lp, "force_invalid", False)),
    il.DEPTH_OUT_OF_RANGE: (lambda lp, c, st: setattr(lp.cfg, "tip_z_min_mm", 3.5),
                            lambda lp, c, st: setattr(lp.cfg, "tip_z_min_mm", None)),
    il.TRACKER_UNHEALTHY: (lambda lp, c, st: st.update(healthy=False),
                           lambda lp, c, st: st.update(healthy=True)),
    il.IN_AVOIDANCE_ZONE: (lambda lp, c, st: None,
                           lambda lp, c, st: c.start_program(st["plan_without_zone"], lp.t_ns)),
    il.NOT_TREATING: (lambda lp, c, st: c.set_phase("reconstruct"),
                      lambda lp, c, st: c.set_phase("treat")),
    il.OPERATOR_ENABLE_RELEASED: (lambda lp, c, st: None,
                                  lambda lp, c, st: c.set_operator_enable(True)),
}


@pytest.mark.parametrize("reason", list(CONDITIONS))
def test_each_condition_alone_stops_firing_in_closed_loop(reason):
    """A wide threshold (200 µm) so the trigger arms even on eq. 12 alone: only the interlock holds it."""
    toy = ToyConfig(seed=3)
    plane = Plane.make(toy.plane_normal, toy.plane_point_mm)
    zones = (((tuple(ring_pattern(plane)[0])), 0.1),) if reason == il.IN_AVOIDANCE_ZONE else ()
    tracking = reason == il.TRACKER_UNHEALTHY
    ctrl, loop, targets = make_treat_loop(200.0, toy=toy, tracking=tracking, zones=zones, enable=False,
                                          n_targets=4)
    st = {"healthy": True,
          "plan_without_zone": Treat(targets, tuple(range(len(targets))), 200.0, 3.0, toy.rcm_mm)}
    if tracking:
        loop.hooks.append(_tracker_hook(st))
    loop.run(0.3)  # learn the bias with the operator's enable released (nothing can fire)
    apply, release = CONDITIONS[reason]
    apply(loop, ctrl, st)
    loop.run(0.1)  # let the condition take hold (vision goes stale only after two frames)
    assert loop.burns == []
    before = dict(ctrl.state().refusal_counts)
    if reason != il.OPERATOR_ENABLE_RELEASED:
        ctrl.set_operator_enable(True)
    loop.run(1.5)
    after = ctrl.state().refusal_counts
    delta = {k: after[k] - before[k] for k in after}
    assert loop.burns == [], f"{reason}: fired while blocked"
    assert delta[reason] > 0
    assert all(v == 0 for k, v in delta.items() if k != reason), delta
    release(loop, ctrl, st)
    loop.run(2.0, stop_when_done=False)
    assert len(loop.burns) >= 1, f"{reason}: did not fire once released"


def test_late_vision_results_are_stale():
    """Results arriving 80 ms after their frame (more than two frames) never allow a fire."""
    ctrl, loop, _ = make_treat_loop(200.0, toy=ToyConfig(seed=4, vision_latency_ns=80e6), n_targets=2)
    loop.run(1.5)
    assert loop.burns == []
    counts = ctrl.state().refusal_counts
    assert counts[il.VISION_STALE] > 0
    assert all(v == 0 for k, v in counts.items() if k != il.VISION_STALE)


def test_fire_requests_carry_increasing_shot_ids_and_the_burnt_targets():
    ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=5), n_targets=2)
    fires = []
    orig = ctrl.on_pose

    def spy(*a, **k):
        out = orig(*a, **k)
        if out.fire is not None:
            fires.append(out.fire)
        return out

    ctrl.on_pose = spy
    loop.run(3.0)
    assert ctrl.program_done and len(fires) == 2
    f = fires[0]
    assert f.target_id == 0 and f.target_index == 0 and f.shot_id == 1
    assert il.evaluate(f.conditions) == []
    assert fires[1].shot_id > f.shot_id
    # the second command knows the first target is burnt
    assert fires[1].conditions.burnt_target_ids == (0,)


def test_laser_event_timeout_faults_and_stops():
    ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=6), n_targets=3)
    loop.hooks.append(lambda lp, t: lp.laser_queue.clear())  # the laser never answers
    loop.run(3.0)
    assert len(loop.burns) == 1
    s = ctrl.state()
    assert s.fault == "laser_event_timeout" and not s.armed and not ctrl.program_done


def test_burn_reported_without_our_command_moves_on_without_firing_twice():
    c, _ = _treat_controller()
    c.on_laser_event(5 * MS, 10, "b1")  # e.g. an operator's pedal fired on target 10
    s = c.state()
    assert s.target_id == 11 and s.burns_done == 1 and s.unexpected_laser_events == 1


def test_set_calibration_forgets_the_bias():
    ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=7), n_targets=1, enable=False)
    loop.run(0.3)
    assert ctrl.estimator.calibrated and ctrl.state().bias_um > 50
    ctrl.set_calibration(ctrl.offset_mm)
    assert not ctrl.estimator.calibrated and ctrl.state().bias_um is None


def test_bad_inputs_fail_closed():
    c, _ = _treat_controller()
    out = c.on_pose(0, [np.nan, 0, 57], R0)
    assert out.goal is None and out.fire is None and c.bad_poses == 1
    c.on_tracker(0, np.diag([2.0, 1, 1, 1]), True)  # not rigid: unhealthy
    assert not c._tracker_ok(0)
    c.on_vision(10 * MS, True, [0, 0, 0], None, None)
    c.on_vision(5 * MS, True, [0, 0, 0], None, None)  # older than the latest: dropped
    assert c.out_of_order_frames == 1


def _fire_once(ctrl, loop, max_s=2.0):
    """Run the toy until the controller fires; the FireRequest."""
    fired = []
    orig = ctrl.on_pose

    def spy(*a, **k):
        out = orig(*a, **k)
        if out.fire is not None:
            fired.append(out.fire)
            loop.laser_queue.clear()  # the test answers for the laser
        return out

    ctrl.on_pose = spy
    end = loop.t_ns + int(max_s * 1e9)
    while not fired and loop.t_ns < end:
        loop.step()
    loop.laser_queue.clear()
    ctrl.on_pose = orig
    assert fired
    return fired[0]


def test_device_refusal_sends_the_trigger_back_to_seeking_the_same_target():
    ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=8), n_targets=2)
    f = _fire_once(ctrl, loop)
    assert ctrl.state().trigger_state == "firing"
    ctrl.on_laser_event(loop.t_ns, f.target_id, -1, fired=False, refusals=["vision_stale"])
    s = ctrl.state()
    assert s.trigger_state == "seeking" and s.target_index == 0 and s.burns_done == 0
    assert s.device_refusal_counts == {"vision_stale": 1}
    loop.run(2.0)
    assert ctrl.program_done  # and it goes on to burn both


def test_goal_held_still_while_the_pulse_runs():
    ctrl, loop, targets = make_treat_loop(50.0, toy=ToyConfig(seed=9), n_targets=2)
    f = _fire_once(ctrl, loop)
    t_ev = loop.t_ns
    ctrl.on_laser_event(t_ev, f.target_id, 0, fired=True, pulse_ns=20 * MS)
    assert ctrl.state().target_index == 1
    held = ctrl._goal_tip.copy()
    p, R = loop.true_pose()
    for k in range(1, 25):
        out = ctrl.on_pose(t_ev + k * MS, p, R)
        if k < 20:
            assert out.goal.mode == "firing"
            np.testing.assert_allclose(out.goal.tip_mm, held)
    assert out.goal.mode in ("servo", "eq12")  # after the pulse: on to target 1


def test_the_treatment_is_done_when_its_last_pulse_has_ended():
    """Not when it began: the probe holds through it, and in lockstep nothing ticks after a program is
    done, so a burn still being laid down (a smear) would never be finished."""
    ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=9), n_targets=1)
    f = _fire_once(ctrl, loop)
    t_ev = loop.t_ns
    ctrl.on_laser_event(t_ev, f.target_id, 0, fired=True, pulse_ns=20 * MS)
    held = ctrl._goal_tip.copy()
    p, R = loop.true_pose()
    for k in range(1, 20):
        out = ctrl.on_pose(t_ev + k * MS, p, R)
        assert not ctrl.program_done and out.goal.mode == "firing", k
        np.testing.assert_allclose(out.goal.tip_mm, held)
        assert ctrl.state().burns_done == 1
    ctrl.on_pose(t_ev + 20 * MS, p, R)
    assert ctrl.program_done


def test_same_events_same_outputs():
    """No wall clock: one seed, one result, bit for bit."""
    runs = []
    for _ in range(2):
        ctrl, loop, _ = make_treat_loop(50.0, toy=ToyConfig(seed=10), n_targets=3)
        loop.run(2.0)
        runs.append([(t, tid, pt.tolist()) for t, tid, pt, _ in loop.burns])
    assert runs[0] == runs[1] and len(runs[0]) == 3


def test_pause_holds_the_trajectory_and_resume_goes_on_from_there():
    c = Controller()
    wps = [(0.0, (0, 0, 3), (0, 0, 20)), (1.0, (2, 0, 3), (0, 0, 20))]
    c.start_program(Trajectory(waypoints=wps), 0)
    p, R = pose_from_goal([0, 0, 3], [0, 0, 20], c.offset_mm)
    np.testing.assert_allclose(c.on_pose(250 * MS, p, R).goal.tip_mm, [0.5, 0, 3])
    c.pause(250 * MS)
    for t_ms in (300, 600, 2_000):                      # held where it was, and never done
        out = c.on_pose(t_ms * MS, p, R)
        assert out.goal.mode == "paused" and out.fire is None and not c.program_done
        np.testing.assert_allclose(out.goal.tip_mm, [0.5, 0, 3])
    c.resume(2_000 * MS)
    np.testing.assert_allclose(c.on_pose(2_250 * MS, p, R).goal.tip_mm, [1.0, 0, 3])   # 0.5 s of motion
    c.on_pose(2_760 * MS, p, R)
    assert c.program_done


def test_pause_holds_a_treatment_and_fires_nothing():
    ctrl, loop, targets = make_treat_loop(50.0, toy=ToyConfig(seed=9), n_targets=2)
    p, R = loop.true_pose()
    ctrl.on_pose(loop.t_ns, p, R)
    held = ctrl._goal_tip.copy()
    ctrl.pause(loop.t_ns)
    for k in range(1, 400):                             # 0.4 s: a whole servo's worth of ticks
        out = ctrl.on_pose(loop.t_ns + k * MS, p, R)
        assert out.fire is None and out.goal.mode == "paused"
        np.testing.assert_allclose(out.goal.tip_mm, held)
    assert ctrl.state().burns_done == 0 and ctrl.paused
    ctrl.resume(loop.t_ns + 400 * MS)
    assert not ctrl.paused and ctrl.on_pose(loop.t_ns + 401 * MS, p, R).goal.mode != "paused"


def test_burns_teach_where_the_treatment_beam_lands_and_the_aim_moves_by_it():
    from services.controller.burn_offset import BurnOffset
    plane = Plane.make((0, 0, 1), (0, 0, 0))
    bo = BurnOffset(max_mm=0.15)
    assert not bo.on_burn_seen(5, (0.0, 0.0, 0.0), plane)            # no pulse of that target: nothing learnt
    for k, beam_x in enumerate((1.0, 1.01, 0.99)):                   # the beam over each pulse, burn 30 um +y
        bo.pulse(k, 1000 * k, 1000 * k + 20)
        for t in range(1000 * k, 1000 * k + 21):
            bo.on_estimate(t, np.array([beam_x, 0.0, 0.0]))
        assert bo.on_burn_seen(k, (beam_x, 0.03, 0.004), plane)      # height is not an offset
    np.testing.assert_allclose(bo.offset_mm, [0.0, 0.03 * 3 / 4, 0.0], atol=1e-12)   # shrunk by one burn
    bo.pulse(9, 5000, 5020)
    bo.on_estimate(5010, np.zeros(3))
    assert not bo.on_burn_seen(9, (0.3, 0.0, 0.0), plane) and bo.rejected == 1   # a neighbour's burn
    bo.pulse(3, 6000, 6020)
    bo.on_estimate(6010, np.zeros(3))
    with pytest.raises(ValueError):
        bo.on_burn_seen(3, (np.nan, 0, 0), plane)
    assert bo.on_burn_seen(3, (0.0, 0.03, 0.0), plane)           # the bad report did not use up the pulse

    # the controller aims short of the target by what it learnt; off, it does not
    for learn in (True, False):
        c, targets = _treat_controller()
        c.config["learn_burn_offset"] = learn
        c.burn_offset.offsets = [np.array([0.0, 0.04, 0.0])]
        goal12, _ = goal_from_target(targets[0], (-6, 0, 20), 3.0)
        p, R = pose_from_goal(goal12, (-6, 0, 20), c.offset_mm)
        c.on_pose(0, p, R)
        beam = c.estimator.estimate_mm
        c.on_vision(0, True, beam, None, None)
        c.on_pose(1 * MS, p, R)
        want = np.linalg.norm((targets[0] - (0, 0.02, 0) if learn else targets[0]) - beam)[..., None]
        assert c.state().beam_error_um == pytest.approx(float(want[0] * 1e3), abs=0.5)


def test_how_far_the_poses_say_the_beam_moved_since_the_frame_that_saw_it():
    c, targets = _treat_controller()
    rcm = (-6, 0, 20)
    goal12, _ = goal_from_target(targets[0], rcm, 3.0)
    assert c.inputs.moved_since_frame_mm(0, (0, 0, 1)) == 0.0          # no frame yet
    for t in range(0, 41):
        p, R = pose_from_goal(np.asarray(goal12) + [0.002 * t, 0, 0], rcm, c.offset_mm)   # 2 mm/s along x
        c.on_pose(t * MS, p, R)
        if t == 10:
            c.on_vision(t * MS, True, c.estimator.geometric_at(t * MS), None, None)
    moved = c.inputs.moved_since_frame_mm(40 * MS, (0, 0, 1))
    beam_then, beam_now = c.estimator.geometric_at(10 * MS), c.estimator.geometric_at(40 * MS)
    assert moved == pytest.approx(np.linalg.norm((beam_now - beam_then)[:2]), rel=1e-9) and 0.05 < moved < 0.08
    # the paper's vision-only filter keeps no pose history: nothing to add
    c.set_algorithm("paper")
    assert c.inputs.moved_since_frame_mm(40 * MS, (0, 0, 1)) == 0.0
