"""The controller against hardware_sim's World, with the true beam (+10 µm noise, 20 ms late, invalid on
saturated frames) standing in for vision. Tests may read the simulator's truth; the controller never does.

The software starts from the nominal straight 54 mm offset, so eq. 12 alone misses by the bent tool's
~0.7 mm: the beam servo has to do the work.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.controller.core import Controller
from services.controller.programs import Treat
from services.controller.servo import Plane
from toy_loop import ring_pattern

world_mod = pytest.importorskip("hardware_sim.world")

VISION_LATENCY_NS = 20_000_000  # as configs/controller.yaml models it: under one frame (assumption)


def run_world(scenario, threshold_um, seed=1, max_s=30.0, record_beam=False, fidelity=None, config=None):
    w = world_mod.World.from_scenario(scenario, seed=seed, **({} if fidelity is None else {"fidelity": fidelity}))
    tr = w.truth()
    plane = Plane.make(tr.surface["normal"], tr.surface["point_mm"])
    centre = w.aim_point_mm - float((w.aim_point_mm - plane.point_mm) @ plane.normal) * plane.normal
    targets = ring_pattern(Plane.make(plane.normal, centre))
    ctrl = Controller(config)
    ctrl.set_calibration(w.tool.nominal_offset_mm)
    ctrl.set_plane(plane.normal, plane.point_mm)
    ctrl.set_phase("treat")
    ctrl.set_operator_enable(True)
    ctrl.start_program(Treat(targets, tuple(range(len(targets))), threshold_um, 3.0, tr.rcm_mm), 0)
    w.set_enabled(True)
    w.set_laser_armed(True)
    rng = np.random.default_rng(seed)
    pending, target_of_burn, last_event_ns = [], {}, None
    est_err, hold_err, held = [], [], None
    stamp = 0
    while stamp < max_s * 1e9 and not ctrl.program_done:
        out = w.step()
        stamp = out.stamp_ns
        for ev in out.laser_events:
            last_event_ns = ev.stamp_ns
            ctrl.on_laser_event(ev.stamp_ns, target_of_burn[ev.burn_id], ev.burn_id, pulse_ns=ev.pulse_ns)
        if out.frame_due:
            t = w.truth()
            ok = t.beam_hit_mm is not None and not t.frame_saturated
            meas = t.beam_hit_mm + rng.normal(0.0, 0.010, 3) if ok else None
            pending.append((stamp + VISION_LATENCY_NS, stamp, ok, meas))
        while pending and pending[0][0] <= stamp:
            _, fs, ok, meas = pending.pop(0)
            ctrl.on_vision(fs, ok, meas, None if ok else "saturated", None)
            if ok:
                held = meas
        a = out.asap
        o = ctrl.on_pose(stamp, a.platform_p_mm, Rotation.from_quat(a.platform_q_xyzw).as_matrix(),
                         a.handle_p_mm, Rotation.from_quat(a.handle_q_xyzw).as_matrix())
        if o.goal is not None:
            w.set_goal(o.goal.tip_mm, o.goal.rcm_mm, o.goal.offset_mm)
        if o.fire is not None:
            bid = w.request_fire()
            assert bid is not None
            target_of_burn[bid] = o.fire.target_id
        if record_beam and held is not None and ctrl.estimator.calibrated and stamp > 0.5e9:
            hit = w.truth().beam_hit_mm
            if hit is not None and ctrl.beam_mm is not None:
                est_err.append(np.linalg.norm(ctrl.beam_mm - hit))
                hold_err.append(np.linalg.norm(held - hit))
    errs = []
    for b in w.truth().burns:
        d = b.center_mm - targets[target_of_burn[b.burn_id]]
        errs.append(np.linalg.norm(d - float(d @ plane.normal) * plane.normal) * 1e3)
    rms = lambda e: 1e3 * float(np.sqrt(np.mean(np.square(e)))) if e else None  # noqa: E731
    return ctrl, np.array(errs), last_event_ns, rms(est_err), rms(hold_err)


@pytest.mark.parametrize("scenario,threshold_um", [("clamped", 20.0), ("clamped", 100.0), ("handheld", 50.0)])
def test_ring_on_the_simulator(scenario, threshold_um):
    ctrl, errs, t_ns, _, _ = run_world(scenario, threshold_um)
    s = ctrl.state()
    print(f"\nsim {scenario} {threshold_um:.0f} um: {len(errs)}/32 burnt, mean {errs.mean():.1f} "
          f"std {errs.std():.1f} max {errs.max():.1f} um, time {t_ns * 1e-9:.2f} s, disarms {s.disarm_count}, "
          f"bias {s.bias_um:.0f} um, refusals { {k: v for k, v in s.refusal_counts.items() if v} }")
    assert ctrl.program_done and len(errs) == 32
    assert s.bias_um > 300  # eq. 12 alone would have missed every target
    assert errs.mean() < threshold_um / 2 and errs.max() < threshold_um


def test_kalman_on_the_simulator_beats_hold_last():
    _, _, _, est_rms, hold_rms = run_world("handheld", 50.0, seed=2, max_s=3.0, record_beam=True)
    print(f"\nsim handheld: beam estimate RMS {est_rms:.1f} um vs holding the last frame {hold_rms:.1f} um")
    assert est_rms < hold_rms / 2
