"""`algorithm: paper` in the controller (docs/paper-baseline.md): eq. 13 from the measured tip, eq. 15 at
kz = 1 along eq. 12's n_tool, and the beam from a Kalman filter on vision alone between frames."""
import numpy as np
import pytest

from protocol import messages as m
from services.controller.config import ALGORITHMS, DEFAULT_CONFIG
from services.controller.core import Controller
from services.controller.kalman import BeamEstimator, VisionBeamFilter
from services.controller.node import ControllerNode
from services.controller.programs import Treat
from services.controller.servo import Approach, Plane, intersect_probe_with_plane, tip_from_pose, unit
from test_node_runs import FakeNode, pose
from toy_loop import pose_from_goal, ring_pattern

MS = 1_000_000
RCM = np.array([-6.0, 0.0, 20.0])


def test_set_algorithm_swaps_the_servo_law_and_the_estimate_and_back():
    c = Controller({"kp": 0.3})
    assert isinstance(c.estimator, BeamEstimator) and c.config["pd_base"] == "goal"
    c.set_algorithm("paper")
    assert c.algorithm == "paper" and isinstance(c.estimator, VisionBeamFilter)
    assert {k: c.config[k] for k in ALGORITHMS["paper"]} == ALGORITHMS["paper"]
    assert c.config["pd_base"] == "tip" and c.config["kz"] == 1.0 and c.config["depth_axis"] == "target"
    c.set_algorithm("micron")
    assert isinstance(c.estimator, BeamEstimator) and c.config == {**DEFAULT_CONFIG, "kp": 0.3}
    with pytest.raises(ValueError, match="unknown algorithm"):
        c.set_algorithm("nope")
    with pytest.raises(ValueError, match="unknown controller config key"):
        Controller(algorithms={"paper": {"kP": 1.0}})          # a bad override fails at start-up
    assert Controller(algorithms={"paper": {"kp": 0.07}}).algorithms["paper"]["kp"] == 0.07


def _project_config() -> tuple[dict, dict]:
    from services.controller.node import load_config
    cfg = load_config()
    return cfg.get("controller", {}), cfg.get("algorithms", {})


def _treating(algorithm: str, config=({}, {})):
    c = Controller(*config)
    c.set_algorithm(algorithm)
    plane = Plane.make((0, 0, 1), (0, 0, 0))
    c.set_plane(plane.normal, plane.point_mm)
    c.set_phase("treat")
    targets = ring_pattern(plane)[:2]
    c.start_program(Treat(targets_mm=targets, target_ids=(0, 1), threshold_um=50.0, d_lim_mm=3.0, rcm_mm=RCM), 0)
    return c, plane, targets


@pytest.mark.parametrize("project", [False, True], ids=["defaults", "controller.yaml"])
def test_paper_goal_is_eq13_from_the_measured_tip_and_eq15_at_kz_1(project):
    """Whatever law micron's configuration runs (configs/controller.yaml's included), a paper treat
    program's goal is eq. 13 from the measured tip plus eq. 15 at kz 1 along eq. 12's n_tool."""
    config = _project_config() if project else ({}, {})
    c, plane, targets = _treating("paper", config)
    _arrive(c, targets[0], (0.08, 0.0, 0.0))   # the frame at the arrival saw the beam where the next does
    # the tip 0.4 mm too high and 0.1 mm aside of eq. 12's goal; vision sees the beam 80 um off the target
    tip = targets[0] + 3.0 * unit(RCM - targets[0]) + np.array([0.1, 0.0, 0.4])
    p, R = pose_from_goal(tip, RCM, c.offset_mm)
    c.on_pose(20 * MS, p, R)
    beam = targets[0] + np.array([0.08, 0.0, 0.0])
    c.on_vision(20 * MS, True, beam, None, None)
    out = c.on_pose(21 * MS, p, R)
    assert out.goal.mode == "servo"
    kp = c.algorithms["paper"]["kp"]
    tip_now = tip_from_pose(p, R, c.offset_mm)
    d_tip = intersect_probe_with_plane(p, tip_now, plane.normal, plane.point_mm)[1]
    expected = tip_now + kp * (targets[0] - beam) + (3.0 - d_tip) * unit(RCM - targets[0])
    np.testing.assert_allclose(out.goal.tip_mm, expected, atol=1e-9)
    # the same inputs under micron's law: from the last goal, kz 0.3 along the goal's own axis
    m_, _, _ = _treating("micron", config)
    m_.on_pose(0, p, R)
    m_.on_vision(0, True, beam, None, None)
    assert np.linalg.norm(m_.on_pose(1 * MS, p, R).goal.tip_mm - expected) > 0.05


def _arrive(c, target, beam_off_mm=(0.0, 0.0, 0.0), t0_ms=0):
    """The paper's transit to `target` done: the tip at eq. 12's goal and a frame exposed there."""
    tip = target + 3.0 * unit(RCM - target)
    p, R = pose_from_goal(tip, RCM, c.offset_mm)
    assert c.on_pose(t0_ms * MS, p, R).goal.mode == "eq12" and c._approach.active
    c.on_vision(t0_ms * MS, True, target + np.asarray(beam_off_mm), None, None)
    out = c.on_pose((t0_ms + 1) * MS, p, R)
    assert out.goal.mode == "eq12" and not c._approach.active
    return out


def test_paper_approaches_each_target_on_eq12_without_firing_then_servos():
    """II: the target's goal position is sent, then the beam error is minimised by visual servoing. The
    transit holds eq. 12's goal and never fires, though the beam it passes over is under the threshold; it
    ends once the tip is at the goal and a frame exposed since has come in, and the servo then starts from
    that frame at rest (not from a constant-velocity filter that followed the move)."""
    c, plane, targets = _treating("paper")
    c.set_operator_enable(True)
    goal12 = targets[0] + 3.0 * unit(RCM - targets[0])
    # on the way: the tip 0.3 mm short, a frame shows the beam passing 10 um from the target, moving fast
    p, R = pose_from_goal(goal12 + np.array([0.3, 0.0, 0.0]), RCM, c.offset_mm)
    for k in range(6):
        c.on_vision(k * 10 * MS, True, targets[0] + np.array([0.2 - 0.04 * k, 0.0, 0.0]), None, None)
        out = c.on_pose(k * 10 * MS + 1, p, R)
        assert out.goal.mode == "eq12" and out.fire is None and c._approach.active
        np.testing.assert_allclose(out.goal.tip_mm, goal12, atol=1e-9)
    # arrived at 100 ms: still eq. 12 until a frame exposed at or after the arrival is in
    p, R = pose_from_goal(goal12, RCM, c.offset_mm)
    assert c.on_pose(100 * MS, p, R).goal.mode == "eq12" and c._approach.active
    c.on_vision(99 * MS, True, targets[0] + np.array([0.01, 0, 0]), None, None)
    assert c.on_pose(101 * MS, p, R).goal.mode == "eq12" and c._approach.active
    c.on_vision(100 * MS, True, targets[0] + np.array([0.01, 0, 0]), None, None)
    c.on_pose(102 * MS, p, R)
    assert not c._approach.active
    np.testing.assert_allclose(c.estimator.predict(150 * MS), targets[0] + np.array([0.01, 0, 0]), atol=1e-9)
    # from there on the servo runs and the shot is taken on the next confirming frame
    c.on_vision(133 * MS, True, targets[0] + np.array([0.01, 0, 0]), None, None)
    out = c.on_pose(133 * MS, p, R)
    assert out.goal.mode == "servo" and out.fire is not None
    # micron's own law has no transit: it servoes (and may fire) as soon as the beam is seen
    m_, _, _ = _treating("micron")
    assert not m_._approach.active


def test_the_transit_hands_over_after_its_limit_when_the_goal_is_out_of_reach():
    c, plane, targets = _treating("paper")
    goal12 = targets[0] + 3.0 * unit(RCM - targets[0])
    p, R = pose_from_goal(goal12 + np.array([0.0, 0.4, 0.0]), RCM, c.offset_mm)   # stuck 0.4 mm away
    limit_ms = Approach.MAX_TRANSIT_NS // MS
    for t in range(0, limit_ms, 50):
        c.on_pose(t * MS, p, R)
        c.on_vision(t * MS, True, targets[0] + np.array([0.0, 0.4, 0.0]), None, None)
    assert c._approach.active
    c.on_pose(limit_ms * MS, p, R)
    c.on_vision(limit_ms * MS, True, targets[0] + np.array([0.0, 0.4, 0.0]), None, None)
    c.on_pose(limit_ms * MS + 1, p, R)
    assert not c._approach.active and c.on_pose(limit_ms * MS + 2, p, R).goal.mode == "servo"


def test_vision_filter_ignores_geometry_and_extrapolates_between_frames():
    """The spot moves at 2 mm/s along x; frames every 33 ms. Between frames the estimate runs on with
    the filtered velocity; the geometric prediction handed to it (1 mm off) changes nothing."""
    f = VisionBeamFilter(q_acc_mm2_per_s3=1.0, r_mm2=1e-10, normal=(0, 0, 1))
    v = np.array([2.0, 0.0, 0.0])
    for k in range(12):
        t = k * 33 * MS
        f.update(t, v * t * 1e-9)
    t_mid = 11 * 33 * MS + 16 * MS
    est = f.predict(t_mid, np.array([5.0, 5.0, 0.0]))
    np.testing.assert_allclose(est, v * t_mid * 1e-9, atol=2e-3)
    assert np.linalg.norm(est - v * 11 * 33 * MS * 1e-9) > 0.025       # it moved on since the frame
    assert f.predict(t_mid, None) is not None and np.allclose(f.predict(t_mid, None), est)
    assert not f.update(5 * 33 * MS, np.zeros(3)) and f.n_rejected == 1   # an older frame is dropped
    f.reset()
    assert not f.calibrated and f.predict(t_mid, np.zeros(3)) is None


def test_a_treat_programs_algorithm_reaches_the_core():
    fake = FakeNode()
    c = ControllerNode(fake, {"algorithms": {"paper": {"kp": 0.03}}})
    surf = m.Surface(surface_id=2, normal=np.array([0.0, 0.0, 1.0]), point_mm=np.zeros(3),
                     axis_u=np.array([1.0, 0.0, 0.0]), axis_v=np.array([0.0, 1.0, 0.0]), inliers=10, samples=10,
                     rms_mm=0.01, H=np.eye(3))
    fake.handlers["vision/surface"](surf)
    treat = m.ControllerProgram(program_id=3, kind="treat", waypoints=[], targets_mm=np.array([[0.0, 0.0, 0.0]]),
                                target_ids=np.array([0], np.int64), threshold_um=100.0, d_lim_mm=3.0, rcm_mm=RCM,
                                mode="automated", rate_hz=1.0, zones=[], tracking=False, calibration_id=-1,
                                surface_id=2, operator_enable=True, run_id=1, algorithm="paper")
    c.on_pose(pose(run_id=1, stamp_ms=1, answer=False))
    c.on_program(treat)
    c.on_pose(pose(run_id=1, stamp_ms=2))
    assert c.program_msg.program_id == 3 and c.core.algorithm == "paper"
    assert c.core.config["kp"] == 0.03 and isinstance(c.core.estimator, VisionBeamFilter)
