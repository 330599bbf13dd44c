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
from services.controller.servo import Plane, intersect_probe_with_plane, tip_from_pose, unit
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
    # the tip 0.4 mm too high and 0.1 mm aside of eq. 12's goal; vision sees the beam 80 um off the target
    tip = targets[0] + 3.0 * unit(RCM - targets[0]) + np.array([0.1, 0.0, 0.4])
    p, R = pose_from_goal(tip, RCM, c.offset_mm)
    c.on_pose(0, p, R)
    beam = targets[0] + np.array([0.08, 0.0, 0.0])
    c.on_vision(0, True, beam, None, None)
    out = c.on_pose(1 * MS, p, R)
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
