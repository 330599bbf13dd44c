"""The session core with a scripted I/O (no Zenoh, no processes): pause holds the motion and the
laser, resume goes on, and the report is written with no simulator and with no scoring service."""
from __future__ import annotations

import json

import numpy as np
import pytest

from orchestrator.report import validate_result
from orchestrator.session import Session
from protocol import messages as m
from protocol.rig import NOMINAL_TIP_OFFSET_MM

CFG = {"rcm_above_tip_mm": 17.0, "d_lim_mm": 3.0, "calibration_scan": {"duration_s": 2.0},
       "reconstruction_sweep": {"duration_s": 2.0}, "zones": [], "treat_timeout_s": 240.0,
       "scoring_timeout_s": 5.0, "scenarios": {"clamped": {"mode": "automated", "tracking": False}}}
DOWN = np.array([1.0, 0.0, 0.0, 0.0])     # the platform turned over: the probe points down (-z)


def _ctrl(program_id: int, kind: str, done: bool, stamp_ns: int, burns: int = 0, planned: int = 0):
    c = _fields(m.ControllerState)
    c.update(stamp_ns=stamp_ns, program_id=program_id, kind=kind, done=done, target_index=-1, burns_done=burns,
             planned=planned, axis=np.array([0.0, 0.0, 1.0]), platform_q_xyzw=DOWN)
    return m.ControllerState(**c)


class RigScript:
    """A rig that answers like the real services would: the device (not the simulator: no reset, no
    post-operative image), a controller that finishes each program a little later, and vision."""

    def __init__(self, session_factory, operator=None, scoring=False, driver="micron"):
        self.sent: list[tuple[str, object]] = []
        self.session = session_factory(self)
        self.operator = operator or (lambda io, what: None)
        self.scoring = scoring
        self.driver = driver
        self.t_ns = 1_000_000_000

    # the SessionIO
    def publish(self, rel, msg):
        self.sent.append((rel, msg))
        if rel == "controller/cmd" and msg.kind in ("trajectory", "treat", "stop", "hold"):
            self.running = msg
            self.started_ns = self.t_ns

    def ask_vision(self, req):
        cal = m.Calibration(**{k: v for k, v in _calibration().items()})
        surf = _surface()
        return m.VisionReply(**{**_reply_defaults(), "ok": True, "calibration": cal,
                                "surface": surf if req.action == "reconstruct" else None})

    def wait(self, until, what, timeout_s):
        for _ in range(200):
            if until():
                return
            self.operator(self, what)
            self.step()
        raise AssertionError(f"the script never satisfied the wait for {what}")

    def alive(self, service):
        return service != "scoring" or self.scoring

    def state_changed(self):
        pass

    # the world
    def step(self):
        s = self.session
        self.t_ns += 10_000_000
        if s.device is None:
            s.on_device(_device(self.driver))
        s.on_pose(_pose(self.t_ns))
        prog = getattr(self, "running", None)
        if prog is None:
            return
        paused = any(r == "controller/cmd" and p.kind == "pause" for r, p in self.sent) and not any(
            r == "controller/cmd" and p.kind == "resume" for r, p in self.sent)
        done = not paused and self.t_ns - self.started_ns > 50_000_000
        n = len(prog.target_ids)
        if prog.kind == "treat" and done and not any(e.fired for e in s.laser):
            for tid in prog.target_ids:
                s.on_laser(m.LaserEvent(**{**_event_defaults(), "stamp_ns": self.t_ns, "target_id": int(tid),
                                           "fired": True}))
        s.on_controller(_ctrl(prog.program_id, prog.kind if prog.kind != "stop" else "none", done, self.t_ns,
                              burns=n if done else 0, planned=n))


def _fields(cls) -> dict:
    out = {}
    for name, spec in cls.specs().items():
        if spec.kind == "array":
            shape = tuple(0 if d is None else d for d in spec.shape)
            out[name] = np.zeros(shape, dtype=spec.dtype or "float64")
        else:
            out[name] = {"int": 0, "float": 0.0, "str": "", "bool": False, "dict": {}, "list": [],
                         "msg": None}.get(spec.kind)
        if spec.choices:
            out[name] = spec.choices[0]
    return out


def _reply_defaults():
    return {**_fields(m.VisionReply), "report": {}, "error": ""}


def _event_defaults():
    return _fields(m.LaserEvent)


def _calibration():
    c = _fields(m.Calibration)
    c.update(calibration_id=1, tip_offset_mm=np.array(NOMINAL_TIP_OFFSET_MM) + [0.1, 0.0, 0.0])
    return c


def _surface():
    s = _fields(m.Surface)
    s.update(surface_id=2, normal=np.array([0.0, 0.0, 1.0]), point_mm=np.array([0.0, 0.0, -57.0]),
             axis_u=np.array([1.0, 0.0, 0.0]), axis_v=np.array([0.0, 1.0, 0.0]), H=np.eye(3))
    return m.Surface(**s)


def _device(driver):
    d = _fields(m.DeviceStatus)
    d.update(driver=driver, state="active", clock="realtime")
    return m.DeviceStatus(**d)


def _pose(t_ns):
    p = _fields(m.AsapPose)
    p.update(stamp_ns=t_ns, platform_q_xyzw=DOWN, handle_q_xyzw=DOWN)
    return m.AsapPose(**p)


def _start(tmp_path):
    return m.SessionCommand(**{**_fields(m.SessionCommand), "command": "start", "scenario": "clamped", "seed": 3,
                               "threshold_um": 100.0, "rate_hz": 1.0, "out_dir": str(tmp_path), "until": ""})


def _cmd(what):
    return m.SessionCommand(**{**_fields(m.SessionCommand), "command": what, "until": ""})


def test_pause_in_treatment_holds_the_motion_and_the_laser_and_resume_goes_on(tmp_path):
    seen = {}

    def operator(io, what):
        s = io.session
        if what == "the treatment" and "paused" not in seen:
            seen["paused"] = len(io.sent)
            s.command(_cmd("pause"))
        elif "paused" in seen and "resumed" not in seen and len(io.sent) > seen["paused"]:
            seen["resumed"] = len(io.sent)
            s.command(_cmd("resume"))

    rig = RigScript(lambda io: Session(io, CFG), operator)
    assert rig.session.run(_start(tmp_path)) == "done"
    after_pause = rig.sent[seen["paused"]:seen["resumed"]]
    kinds = [(r, getattr(p, "kind", None), getattr(p, "permitted", None)) for r, p in after_pause]
    # the laser's permission goes first, then the controller holds the program where it is
    assert kinds[:2] == [("device/cmd/permit", None, False), ("controller/cmd", "pause", None)]
    after_resume = [(r, getattr(p, "kind", None), getattr(p, "permitted", None)) for r, p in rig.sent[seen["resumed"]:]]
    assert after_resume[:2] == [("controller/cmd", "resume", None), ("device/cmd/permit", None, True)]
    grants = {p.grant_id for r, p in rig.sent if r == "device/cmd/permit" and p.permitted}
    assert len(grants) == 2        # resuming takes a new grant: the paused one is dead at the device
    # no new treatment was sent: the paused one went on
    assert [p.kind for r, p in rig.sent if r == "controller/cmd"].count("treat") == 1
    assert rig.session.phases.phase == "done"


def test_report_without_the_simulator_or_scoring_is_valid_and_says_so(tmp_path):
    rig = RigScript(lambda io: Session(io, CFG), scoring=False)
    assert rig.session.run(_start(tmp_path)) == "done"
    result = json.loads((tmp_path / "result.json").read_text())
    validate_result(result)
    assert result["summary"]["burnt"] == 0 and result["treat"]["burns"] == len(result["targets"]) > 0
    assert "no scoring service" in result["scoring"] and "invalid" not in result


def test_report_with_scoring_but_no_postop_image_does_not_wait_for_one(tmp_path):
    def score_when_asked(io, what):
        s = io.session
        if what == "the scoring service" and s.score is None:
            plan = next(p for r, p in io.sent if r == "session/plan")
            targets = [m.TargetScore(**{**_fields(m.TargetScore), "target_id": t.target_id, "burnt": True,
                                        "burn_mm": t.p_mm, "burn_uv_mm": t.uv_mm + 0.01, "error_um": 14.1,
                                        "image_error_um": -1.0}) for t in plan.targets]
            s.on_score(m.Score(**{**_fields(m.Score), "plan_id": plan.plan_id, "targets": targets,
                                  "summary": {"mean_um": 14.1}, "image_summary": {}}))

    rig = RigScript(lambda io: Session(io, CFG), score_when_asked, scoring=True)
    assert rig.session.run(_start(tmp_path)) == "done"
    result = json.loads((tmp_path / "result.json").read_text())
    validate_result(result)
    s = result["summary"]
    assert s["burnt"] == s["planned"] == len(result["targets"]) and s["mean_um"] == pytest.approx(14.1)
    assert result["image_summary"] is None and "no post-operative image" in result["image_scoring"]


def test_the_sessions_algorithm_goes_to_vision_and_the_controller_and_into_the_result(tmp_path):
    """`--algorithm paper` is the session's: it travels in every calibrate/reconstruct request and in the
    treat program (the services' own configuration says what it means), and result.json records it."""
    asked = []

    class Recording(RigScript):
        def ask_vision(self, req):
            asked.append(req)
            return super().ask_vision(req)

    rig = Recording(lambda io: Session(io, CFG))
    start = m.SessionCommand(**{**_start(tmp_path).__dict__, "algorithm": "paper"})
    assert rig.session.run(start) == "done"
    assert [(r.action, r.algorithm) for r in asked] == [("calibrate", "paper"), ("reconstruct", "paper")]
    treats = [p for r, p in rig.sent if r == "controller/cmd" and p.kind == "treat"]
    assert [p.algorithm for p in treats] == ["paper"]
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["algorithm"] == "paper"
    # micron's by default (a start without it, e.g. the web page's)
    assert _start(tmp_path).algorithm == "micron"


def test_a_saved_calibration_replaces_the_scan_and_the_run_folder_keeps_a_copy(tmp_path):
    """`micron session --calibration`: vision loads the file (no scan program goes out), the session
    goes on from the sweep, and the run folder holds the calibration it ran with."""
    asked = []

    class Recording(RigScript):
        def ask_vision(self, req):
            asked.append(req)
            reply = super().ask_vision(req)
            return m.VisionReply(**{**reply.__dict__, "report": {"loaded_from": req.path}}) \
                if req.action == "load_calibration" else reply

    saved = tmp_path / "earlier" / "calibration.json"
    saved.parent.mkdir()
    saved.write_text('{"made": "earlier"}')
    out = tmp_path / "run"
    rig = Recording(lambda io: Session(io, CFG))
    assert rig.session.run(m.SessionCommand(**{**_start(out).__dict__, "calibration": str(saved)})) == "done"
    assert [(r.action, r.path) for r in asked] == [("load_calibration", str(saved)), ("reconstruct", "")]
    trajectories = [p for r, p in rig.sent if r == "controller/cmd" and p.kind == "trajectory"]
    assert len(trajectories) == 1          # the sweep only
    assert (out / "calibration.json").read_text() == saved.read_text()
    result = json.loads((out / "result.json").read_text())
    assert result["calibration"] == {"loaded_from": str(saved)}
    # the offset the session plans with is the loaded calibration's
    assert np.allclose(rig.session.offset_mm, _calibration()["tip_offset_mm"])
    # a scan otherwise; and every trajectory rests REST_S past the window vision is asked about
    asked.clear()
    rig = Recording(lambda io: Session(io, CFG))
    assert rig.session.run(_start(tmp_path / "scanned")) == "done"
    assert [r.action for r in asked] == ["calibrate", "reconstruct"]
    scan = next(p for r, p in rig.sent if r == "controller/cmd" and p.kind == "trajectory")
    assert scan.waypoints[-1].t_s == pytest.approx(CFG["calibration_scan"]["duration_s"] + 0.1)
    assert asked[0].end_ns - asked[0].start_ns == int(CFG["calibration_scan"]["duration_s"] * 1e9)
