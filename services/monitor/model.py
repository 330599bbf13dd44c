"""What a monitor knows about the rig, built from the messages it hears (no zenoh here).

Fed decoded messages in arrival order; read by the terminal monitor and the web monitor. It keeps:
each service's health from its heartbeat; the session's phase and progress; the plan; the
controller's current target, beam error, distance to the surface and refusal counts; the device's
refusals; and every burn with its error: the scoring service's (from simulator truth) when it has
spoken, else the controller's estimate at the moment it asked to fire (`device/cmd/laser`).

Burn positions are kept in the eye's frame at plan time (the tracker's `T_3d` maps that frame to
now), so that drawn over the live image they move with the eye, as the burns do.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from protocol import messages as m

ALIVE_S = 2.5      # heartbeats come at 1 Hz: two missed is late
SILENT_S = 5.0
ACTIVE_PHASES = ("calibrate", "reconstruct", "plan", "treat", "report", "paused")


@dataclass
class Health:
    heartbeat: m.Heartbeat
    seen_s: float
    status: m.ServiceStatus | None = None


@dataclass
class Burn:
    burn_id: int
    target_id: int
    stamp_ns: int
    estimate_um: float | None            # the controller's beam error when it asked to fire
    at_plan_mm: np.ndarray | None        # estimated burn centre, plan-time eye frame (ASAP mm)
    scored_um: float | None = None       # from the scoring service

    @property
    def error_um(self) -> float | None:
        return self.scored_um if self.scored_um is not None else self.estimate_um

    @property
    def source(self) -> str:
        return "scoring" if self.scored_um is not None else "estimate" if self.estimate_um is not None else ""


@dataclass
class MonitorModel:
    clock: Callable[[], float] = time.monotonic
    services: dict[str, Health] = field(default_factory=dict)
    session: m.SessionState | None = None
    activity: m.SessionProgress | None = None     # what the session is doing and how far it is
    plan: m.Plan | None = None
    ctrl: m.ControllerState | None = None
    device: m.DeviceStatus | None = None
    calibration: m.Calibration | None = None
    tracker: m.TrackerPose | None = None
    vision: m.VisionResult | None = None
    score: m.Score | None = None
    burns: list[Burn] = field(default_factory=list)
    fire_requests: dict[int, m.LaserFire] = field(default_factory=dict)   # target id -> latest request
    device_refusals: Counter = field(default_factory=Counter)
    ctrl_refusals: dict = field(default_factory=dict)                     # of the latest treatment
    frames: Counter = field(default_factory=Counter)                      # camera -> frames seen

    # ------------------------------------------------------------ input
    def on_message(self, msg: m.Message) -> None:
        handler = _HANDLERS.get(type(msg))
        if handler is not None:
            handler(self, msg)

    def _heartbeat(self, hb: m.Heartbeat) -> None:
        old = self.services.get(hb.service)
        self.services[hb.service] = Health(hb, self.clock(), old.status if old else None)

    def _status(self, st: m.ServiceStatus) -> None:
        h = self.services.get(st.service)
        if h is not None:
            h.status = st

    def _session(self, st: m.SessionState) -> None:
        before = self.session.phase if self.session is not None else None
        if st.phase in ACTIVE_PHASES and before in ("idle", "done", "aborted") and st.phase != "paused":
            self.new_session()
        self.session = st

    def new_session(self) -> None:
        """A session starts: what belonged to the last one goes."""
        self.plan, self.score, self.tracker = None, None, None
        self.burns.clear()
        self.fire_requests.clear()
        self.device_refusals.clear()
        self.ctrl_refusals = {}

    def _plan(self, plan: m.Plan) -> None:
        if self.plan is None or plan.plan_id != self.plan.plan_id:
            self.burns.clear()
            self.fire_requests.clear()
            self.device_refusals.clear()
            self.ctrl_refusals = {}
            self.score = None
            self.tracker = None  # a new plan is the tracker's new reference
        self.plan = plan

    def _ctrl(self, st: m.ControllerState) -> None:
        self.ctrl = st
        if st.kind == "treat":
            self.ctrl_refusals = dict(st.refusals)

    def _fire(self, req: m.LaserFire) -> None:
        self.fire_requests[req.target_id] = req

    def _laser(self, ev: m.LaserEvent) -> None:
        if not ev.fired:
            self.device_refusals.update(ev.refusals or ["unspecified"])
            return
        if any(b.burn_id == ev.burn_id for b in self.burns):
            return
        req = self.fire_requests.get(ev.target_id)
        estimate = req.beam_error_um if req is not None and req.beam_error_um >= 0 else None
        at_plan = None
        if self.ctrl is not None and np.any(self.ctrl.beam_mm):
            at_plan = self._to_plan_frame(np.asarray(self.ctrl.beam_mm, float))
        self.burns.append(Burn(ev.burn_id, ev.target_id, ev.stamp_ns, estimate, at_plan))
        self._apply_score()

    def _score(self, s: m.Score) -> None:
        if self.plan is not None and s.plan_id != self.plan.plan_id:
            return
        self.score = s
        self._apply_score()

    def _apply_score(self) -> None:
        if self.score is None:
            return
        by_target = {t.target_id: t for t in self.score.targets if t.burnt and t.error_um >= 0}
        for b in self.burns:
            t = by_target.get(b.target_id)
            b.scored_um = float(t.error_um) if t is not None else b.scored_um

    # ------------------------------------------------------------ derived
    def health(self) -> list[tuple[str, str, Health | None]]:
        """(name, alive | late | silent, health) of every service heard, by name."""
        now = self.clock()
        out = []
        for name in sorted(self.services):
            h = self.services[name]
            age = now - h.seen_s
            out.append((name, "alive" if age < ALIVE_S else "late" if age < SILENT_S else "silent", h))
        return out

    def progress(self) -> tuple[int, int]:
        """(burns done, planned) of the current session."""
        planned = len(self.plan.targets) if self.plan is not None else 0
        burnt = {b.target_id for b in self.burns}
        c = self.ctrl
        if c is not None and c.kind == "treat":
            burnt |= set(c.burnt_ids)
            planned = planned or c.planned
        done = max(len(burnt), len(self.burns))
        if not planned and self.session is not None:
            planned, done = max(planned, self.session.planned), max(done, self.session.burnt)
        return done, planned

    def current_target(self) -> m.Target | None:
        c = self.ctrl
        if c is None or c.kind != "treat" or c.target_index < 0 or self.plan is None:
            return None
        return self.plan.targets[c.target_index] if c.target_index < len(self.plan.targets) else None

    def beam_error_um(self) -> float | None:
        c = self.ctrl
        return c.beam_error_um if c is not None and c.kind == "treat" and c.beam_error_um >= 0 else None

    def d_tip_mm(self) -> float | None:
        c = self.ctrl
        return c.d_tip_mm if c is not None and c.d_tip_mm >= 0 else None

    def refusals(self) -> dict[str, dict[str, int]]:
        return {"controller": dict(self.ctrl_refusals), "device": dict(self.device_refusals)}

    def summary(self) -> dict:
        errs = [b.error_um for b in self.burns if b.error_um is not None]
        sources = {b.source for b in self.burns if b.source}
        out = {"burns": len(self.burns), "mean_um": float(np.mean(errs)) if errs else None,
               "max_um": float(np.max(errs)) if errs else None,
               "source": "scoring" if sources == {"scoring"} else "estimate" if sources == {"estimate"}
               else "mixed" if sources else ""}
        if self.score is not None:
            out["scoring"] = dict(self.score.summary)
            out["scoring_image"] = dict(self.score.image_summary)
        return out

    # ------------------------------------------------------------ geometry
    def eye_motion(self) -> np.ndarray:
        """4×4 plan-time eye -> now (identity when no tracker pose has come for this plan)."""
        t = self.tracker
        return np.asarray(t.T_3d, float) if t is not None else np.eye(4)

    def _to_plan_frame(self, p_mm: np.ndarray) -> np.ndarray:
        T = self.eye_motion()
        return (np.linalg.inv(T) @ np.append(p_mm, 1.0))[:3]

    def _now(self, p_plan_mm: np.ndarray) -> np.ndarray:
        return (self.eye_motion() @ np.append(p_plan_mm, 1.0))[:3]

    def project_left(self, p_mm: np.ndarray) -> tuple[float, float] | None:
        """Left-image pixel (u, v) of an ASAP point, with vision's calibration; None without one."""
        if self.calibration is None:
            return None
        x = np.asarray(self.calibration.M_left, float) @ np.append(p_mm, 1.0)
        if abs(x[2]) < 1e-12:
            return None
        return float(x[0] / x[2]), float(x[1] / x[2])

    def uv_fit(self):
        """ASAP mm -> plan (u, v) mm, fitted on the plan's targets (None with fewer than 3)."""
        if self.plan is None or len(self.plan.targets) < 3:
            return None
        P = np.array([np.append(t.p_mm, 1.0) for t in self.plan.targets])
        UV = np.array([t.uv_mm for t in self.plan.targets])
        A, *_ = np.linalg.lstsq(P, UV, rcond=None)
        return lambda p: (np.append(p, 1.0) @ A)

    # ------------------------------------------------------------ the web page's view
    def snapshot(self) -> dict:
        """Everything the web page draws, as JSON-ready data."""
        done, planned = self.progress()
        tgt = self.current_target()
        c, d, s = self.ctrl, self.device, self.session
        burnt_ids = {b.target_id for b in self.burns} | (set(c.burnt_ids) if c is not None and c.kind == "treat" else set())
        err_by_target = {b.target_id: (b.error_um, b.source) for b in self.burns}
        fit = self.uv_fit()
        plan = None
        image: dict = {"calibrated": self.calibration is not None, "targets": [], "burns": [],
                       "beam_px": None, "tip_px": None}
        if self.plan is not None:
            plan = {"plan_id": self.plan.plan_id, "threshold_um": self.plan.threshold_um, "targets": [], "zones": []}
            for t in self.plan.targets:
                e, src = err_by_target.get(t.target_id, (None, ""))
                plan["targets"].append({"id": t.target_id, "uv_mm": [float(x) for x in t.uv_mm],
                                        "burnt": t.target_id in burnt_ids, "error_um": e, "source": src,
                                        "current": tgt is not None and t.target_id == tgt.target_id})
                px = self.project_left(self._now(np.asarray(t.p_mm, float)))
                if px is not None:
                    image["targets"].append({"id": t.target_id, "px": px, "burnt": t.target_id in burnt_ids,
                                             "current": tgt is not None and t.target_id == tgt.target_id})
            if fit is not None:
                for z in self.plan.zones:
                    plan["zones"].append({"uv_mm": [float(x) for x in fit(np.asarray(z.center_mm, float))],
                                          "radius_mm": float(z.radius_mm)})
        for b in self.burns:
            px = self.project_left(self._now(b.at_plan_mm)) if b.at_plan_mm is not None else None
            uv = [float(x) for x in fit(b.at_plan_mm)] if fit is not None and b.at_plan_mm is not None else None
            image["burns"].append({"burn_id": b.burn_id, "target_id": b.target_id, "px": px, "uv_mm": uv,
                                   "error_um": b.error_um, "source": b.source})
        v = self.vision
        if v is not None:
            image["beam_px"] = [float(x) for x in v.beam_left_px] if v.beam_valid else None
            image["tip_px"] = [float(x) for x in v.tip_left_px] if v.tip_valid else None
            image["beam_reason"] = v.beam_reason
        return {
            "services": [{"name": n, "state": st, "pid": h.heartbeat.pid, "uptime_s": h.heartbeat.uptime_s,
                          "rejected": h.heartbeat.rejected} for n, st, h in self.health()],
            "session": None if s is None else {
                "phase": s.phase, "scenario": s.scenario, "seed": s.seed, "threshold_um": s.threshold_um,
                "running_mean_um": s.running_mean_um if s.running_mean_um >= 0 else None,
                "out_dir": s.out_dir, "detail": s.detail},
            "progress": {"burnt": done, "planned": planned},
            "controller": None if c is None else {
                "kind": c.kind, "goal_mode": c.goal_mode, "armed": c.armed, "fault": c.fault,
                "target_id": tgt.target_id if tgt is not None else None,
                "target_uv_mm": [float(x) for x in tgt.uv_mm] if tgt is not None else None,
                "beam_error_um": self.beam_error_um(), "d_tip_mm": self.d_tip_mm()},
            "device": None if d is None else {
                "state": d.state, "driver": d.driver, "enabled": d.enabled, "laser_armed": d.laser_armed,
                "saturated": d.saturated, "clock": d.clock, "detail": d.detail},
            "refusals": self.refusals(),
            "summary": self.summary(),
            "plan": plan,
            "image": image,
            "frames": dict(self.frames),
        }


def _setter(attr: str):
    def set_(model: MonitorModel, msg: m.Message) -> None:
        setattr(model, attr, msg)
    return set_


def _camera(model: MonitorModel, f: m.CameraFrame) -> None:
    model.frames[f.camera] += 1


_HANDLERS: dict[type, Callable[[MonitorModel, m.Message], None]] = {
    m.Heartbeat: MonitorModel._heartbeat,
    m.ServiceStatus: MonitorModel._status,
    m.SessionState: MonitorModel._session,
    m.SessionProgress: _setter("activity"),
    m.Plan: MonitorModel._plan,
    m.ControllerState: MonitorModel._ctrl,
    m.LaserFire: MonitorModel._fire,
    m.LaserEvent: MonitorModel._laser,
    m.Score: MonitorModel._score,
    m.DeviceStatus: _setter("device"),
    m.Calibration: _setter("calibration"),
    m.TrackerPose: _setter("tracker"),
    m.VisionResult: _setter("vision"),
    m.CameraFrame: _camera,
}

# the keys a monitor listens to (below the namespace), each decoded as the key table says; not
# `*/status`, which also matches `device/status` (a DeviceStatus): the heartbeat carries the counts
KEYS = ("*/heartbeat", "session/state", "session/progress", "session/plan", "controller/state", "device/status",
        "device/cmd/laser", "device/laser/event", "scoring/result", "vision/calibration", "tracker/pose",
        "vision/result")
