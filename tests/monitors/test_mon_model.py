"""The monitors' shared model: health, progress, burns and their errors, and the image overlay."""
from __future__ import annotations

import dataclasses
import json

import numpy as np

from protocol import messages as m
from services.monitor import tui
from services.monitor.model import MonitorModel
from rich.console import Console
from tests.foundation.test_protocol import sample


def make(cls, **fields):
    """A message of `cls` with these fields, the others from a sample: a field added to a message
    later does not break the tests that do not read it."""
    return dataclasses.replace(sample(cls), **fields)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def plan(plan_id: int = 1) -> m.Plan:
    uv = [(-0.5, 0.0), (0.5, 0.0), (0.0, 0.6)]
    return make(m.Plan, plan_id=plan_id, stamp_ns=10, threshold_um=100.0, surface_id=1,
                targets=[make(m.Target, target_id=i, uv_mm=np.array(p), p_mm=np.array([p[0], p[1], 0.0]))
                         for i, p in enumerate(uv)],
                zones=[make(m.Zone, center_mm=np.array([0.0, 0.3, 0.0]), radius_mm=0.1)])


def ctrl(target_index: int, burnt: list[int], beam=(0.0, 0.0, 0.0)) -> m.ControllerState:
    return make(m.ControllerState, stamp_ns=20, program_id=3, kind="treat", done=False, target_index=target_index,
                burns_done=len(burnt), planned=3, beam_error_um=42.0, d_tip_mm=1.25, armed=True,
                beam_mm=np.array(beam, float), goal_mode="servo", fault="", refusals={"beam_invalid": 4},
                burnt_ids=burnt)


def calibration() -> m.Calibration:
    # 100 px per mm, image centre (400, 300), looking down -z: a point's px is linear in (x, y)
    M = np.array([[100.0, 0.0, 0.0, 400.0], [0.0, -100.0, 0.0, 300.0], [0.0, 0.0, 0.0, 1.0]])
    return make(m.Calibration, calibration_id=1, M_left=M, M_right=M)


def state(phase: str) -> m.SessionState:
    return make(m.SessionState, stamp_ns=0, phase=phase, scenario="clamped", seed=1, threshold_um=100.0,
                planned=0, burnt=0, running_mean_um=-1.0, out_dir="/runs/a", detail="")


def heartbeat(name: str) -> m.Heartbeat:
    return make(m.Heartbeat, service=name, pid=12, version="0.1.0", uptime_s=3.0, rejected=0)


def test_health_follows_heartbeat_age():
    clock = Clock()
    model = MonitorModel(clock=clock)
    model.on_message(heartbeat("vision"))
    clock.t += 1.0
    model.on_message(heartbeat("tracker"))
    clock.t += 2.0
    assert [(n, s) for n, s, _ in model.health()] == [("tracker", "alive"), ("vision", "late")]
    clock.t += 10.0
    assert {s for _, s, _ in model.health()} == {"silent"}


def test_burns_carry_the_estimate_then_the_score():
    model = MonitorModel()
    for msg in (state("idle"), state("calibrate"), calibration(), plan(), ctrl(0, [], beam=(-0.49, 0.0, 0.0))):
        model.on_message(msg)
    assert model.progress() == (0, 3)
    assert model.current_target().target_id == 0 and model.beam_error_um() == 42.0 and model.d_tip_mm() == 1.25
    model.on_message(make(m.LaserFire, stamp_ns=30, shot_id=1, target_id=0, beam_error_um=38.5))
    model.on_message(make(m.LaserEvent, stamp_ns=31, target_id=0, fired=True, burn_id=0, pulse_ns=1, refusals=[]))
    model.on_message(make(m.LaserEvent, stamp_ns=32, target_id=1, fired=False, burn_id=-1, pulse_ns=0,
                            refusals=["pulse_in_progress"]))
    model.on_message(ctrl(1, [0]))
    assert model.progress() == (1, 3)
    assert [(b.target_id, b.error_um, b.source) for b in model.burns] == [(0, 38.5, "estimate")]
    assert model.refusals() == {"controller": {"beam_invalid": 4}, "device": {"pulse_in_progress": 1}}

    snap = json.loads(json.dumps(model.snapshot(), allow_nan=False))   # the page's JSON, no NaN
    assert snap["progress"] == {"burnt": 1, "planned": 3}
    assert snap["image"]["calibrated"]
    px = {t["id"]: t["px"] for t in snap["image"]["targets"]}
    assert np.allclose(px[1], (450.0, 300.0)) and np.allclose(px[2], (400.0, 240.0))
    burn = snap["image"]["burns"][0]
    assert np.allclose(burn["px"], (351.0, 300.0)) and np.allclose(burn["uv_mm"], (-0.49, 0.0), atol=1e-9)
    assert np.allclose(snap["plan"]["zones"][0]["uv_mm"], (0.0, 0.3))
    assert [t["burnt"] for t in snap["plan"]["targets"]] == [True, False, False]
    assert snap["plan"]["targets"][1]["current"]

    # built from a sample: only the fields the model reads are set, so new fields do not break this
    target = dataclasses.replace(sample(m.TargetScore), target_id=0, burnt=True, error_um=21.0)
    score = dataclasses.replace(sample(m.Score), plan_id=1, summary={"planned": 3, "burnt": 1, "mean_um": 21.0},
                                image_summary={}, targets=[target])
    model.on_message(score)
    assert [(b.error_um, b.source) for b in model.burns] == [(21.0, "scoring")]
    assert model.summary()["source"] == "scoring"

    text = _render(model)
    assert "1 of 3" in text and "beam_invalid" in text and "pulse_in_progress" in text and "servo" in text

    model.on_message(state("done"))
    model.on_message(state("calibrate"))   # the next session starts afresh
    assert model.burns == [] and model.plan is None and model.refusals()["device"] == {}


def test_the_eye_moves_the_overlay():
    model = MonitorModel()
    for msg in (calibration(), plan(), ctrl(0, [], beam=(-0.5, 0.0, 0.0))):
        model.on_message(msg)
    model.on_message(make(m.LaserFire, stamp_ns=30, shot_id=1, target_id=0, beam_error_um=10.0))
    model.on_message(make(m.LaserEvent, stamp_ns=31, target_id=0, fired=True, burn_id=0, pulse_ns=1, refusals=[]))
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.0, 0.0)   # the eye moved 0.2 mm along x since the plan
    model.on_message(make(m.TrackerPose, stamp_ns=40, seq=1, T_3d=T, lost=False, healthy=True))
    snap = model.snapshot()
    assert np.allclose(snap["image"]["targets"][0]["px"], (400.0 - 50.0 + 20.0, 300.0))
    assert np.allclose(snap["image"]["burns"][0]["px"], (370.0, 300.0))


def _render(model: MonitorModel) -> str:
    console = Console(width=140, record=True, file=open("/dev/null", "w"))
    console.print(tui.render(model, "header"))
    return console.export_text()


def test_rate_cap_keeps_half_of_a_jittery_30_hz_source_at_15_fps():
    from services.monitor.rate import RateCap
    rng = np.random.default_rng(1)
    cap = RateCap(15.0)
    arrivals = np.arange(300) / 30.0 + rng.uniform(-0.006, 0.006, 300)
    passed = sum(cap.due(t) for t in arrivals)
    assert 140 <= passed <= 151          # 10 s at 15 fps, jitter costing next to nothing
    assert sum(RateCap(15.0).due(t) for t in np.arange(100) / 5.0) == 100   # a slow source passes whole
    assert sum(RateCap(0).due(t) for t in arrivals) == 300                 # 0: no cap


def test_a_narrow_terminal_squeezes_numbers_not_service_names():
    """The live monitor once showed "con…" and "orc…": a long session row took the width from them."""
    model = MonitorModel()
    names = ["controller", "foxglove", "hardware_sim", "orchestrator", "recorder", "scoring", "tracker", "vision"]
    for name in names:
        model.on_message(heartbeat(name))
    model.on_message(dataclasses.replace(state("treat"), detail="a detail long enough to want the whole width " * 3))
    console = Console(width=100, record=True, file=open("/dev/null", "w"))
    console.print(tui.render(model, "header"))
    text = console.export_text()
    assert all(f"{name} " in text for name in names), text
