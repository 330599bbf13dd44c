"""A simulated rig brought to the moment treatment begins, the way a session brings it there.

The session calibrates the cameras and the tool offset from a scan (vision on rendered frames and
ASAP poses), reconstructs the surface from a sweep of the aiming beam, and plans the pattern on that
plane where the probe's axis meets it. `prepare()` runs the same motion programs
(orchestrator.motion, with configs/session.yaml's arguments) on an in-process World and the same
vision core (services.vision.pipeline) on its images, so what the environment hands a policy is
what the software itself would know: estimates, never the simulator's truth. The one truth it keeps
(`plan_eye_T`, the eye's pose when the plan was made) is for scoring, as the scoring service does.
"""
from __future__ import annotations

import fcntl
import hashlib
import inspect
import os
import pickle
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from hardware_sim.world import World
from protocol.rig import NOMINAL_TIP_OFFSET_MM

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
NOMINAL_OFFSET_MM = np.array(NOMINAL_TIP_OFFSET_MM)   # the software's offset before calibration
# configs/session.yaml (what `micron session` runs) or its quick variant (tests, demos)
CALIBRATIONS = {"session": (), "quick": ("session-quick.yaml",)}


def session_config(calibration: str | dict = "session") -> dict:
    """configs/session.yaml with the named variant (or a dict of the same keys) merged over it."""
    cfg = yaml.safe_load((CONFIGS / "session.yaml").read_text())
    if isinstance(calibration, dict):
        layers = [calibration]
    elif calibration in CALIBRATIONS:
        layers = [yaml.safe_load((CONFIGS / f).read_text()) or {} for f in CALIBRATIONS[calibration]]
    else:
        raise ValueError(f"calibration {calibration!r}: one of {', '.join(CALIBRATIONS)} or a dict of session.yaml keys")
    for layer in layers:
        for k, v in layer.items():
            cfg[k] = {**cfg[k], **v} if isinstance(v, dict) and isinstance(cfg.get(k), dict) else v
    return cfg


def fidelities() -> tuple[str, ...]:
    """The simulator's fidelity profiles (configs/scenarios), or only the ideal one where it has no others."""
    from hardware_sim import params
    return tuple(getattr(params, "FIDELITIES", ("ideal",)))


def make_world(scenario: str, seed: int, fidelity: str | None, sim_overrides: dict | None = None) -> World:
    """`sim_overrides` (a nested dict merged into the scenario's `sim:`) is for benches that vary a
    world parameter; the software never sees it."""
    if sim_overrides:
        return World.from_scenario(scenario, seed=seed, overrides=sim_overrides, fidelity=fidelity or "ideal")
    if "fidelity" in inspect.signature(World.from_scenario).parameters:
        if fidelity is None:
            return World.from_scenario(scenario, seed=seed)
        return World.from_scenario(scenario, seed=seed, fidelity=fidelity)
    if fidelity not in (None, "ideal"):
        raise ValueError(f"fidelity {fidelity!r}: this simulator has only the ideal profile")
    return World.from_scenario(scenario, seed=seed)


@dataclass(frozen=True, eq=False)
class RigKnowledge:
    """What the software knows when treatment begins (ASAP mm): its calibration, its plane, its plan."""

    M_left: np.ndarray               # 3x4 projection matrices from the calibration (refined on the sweep)
    M_right: np.ndarray
    tip_offset_mm: np.ndarray        # calibrated tool offset, platform frame
    plane_normal: np.ndarray         # reconstructed surface
    plane_point_mm: np.ndarray
    plane_H: np.ndarray              # left image -> plane homography (the tracker lifts with it)
    plan_origin_mm: np.ndarray       # the plan's surface frame: (u, v) mm -> origin + u axis_u + v axis_v
    plan_axis_u: np.ndarray
    plan_axis_v: np.ndarray
    targets_uv_mm: np.ndarray        # (N, 2) the pattern, surface mm
    targets_mm: np.ndarray           # (N, 3) the same on the plane, ASAP mm at plan time
    zones_uv_mm: np.ndarray          # (K, 2) avoidance disks' centres, surface mm
    zones_radius_mm: np.ndarray      # (K,)
    zones_mm: np.ndarray             # (K, 3)
    rcm_mm: np.ndarray               # the remote centre of motion the treatment keeps
    neutral_tip_mm: np.ndarray       # tip at plan time (from the ASAP pose and the calibrated offset)
    tool_axis: np.ndarray            # probe axis then, unit, toward the surface
    d_lim_mm: float                  # tip-to-surface distance to hold
    depth_tolerance_mm: float
    tracking: bool                   # the eye moves: targets move with it (the tracker's job)
    plan_stamp_ns: int
    reports: dict = field(default_factory=dict)
    image_lag_s: float = 0.0         # the calibration's fitted lag of a frame's content behind its stamp

    def as_dict(self) -> dict:
        """Fresh copies (a policy may keep them; nothing it does changes the environment's)."""
        out = {}
        for k in self.__dataclass_fields__:
            v = getattr(self, k)
            out[k] = v.copy() if isinstance(v, np.ndarray) else v
        out.pop("reports")
        return out


@dataclass
class PreparedRig:
    world: World
    knowledge: RigKnowledge
    plan_eye_T: np.ndarray           # truth: the eye's pose at plan time (scoring only)
    recent_asap: list                # the last ASAP samples (oldest first)
    goal_tip_mm: np.ndarray          # the goal last commanded (the sweep's end) and its RCM
    goal_rcm_mm: np.ndarray
    cpu_s: float                     # process time the preparation took


def neutral(sample, offset_mm: np.ndarray, rcm_above_tip_mm: float):
    """Tip, probe axis and RCM of one ASAP sample with an offset (as the session's `neutral()`)."""
    R = Rotation.from_quat(sample.platform_q_xyzw).as_matrix()
    tip = sample.platform_p_mm + R @ offset_mm
    axis = R @ offset_mm / np.linalg.norm(offset_mm)
    return tip, axis, tip - rcm_above_tip_mm * axis


class _Vision:
    """The vision node's bookkeeping without the node: frames processed in order, each filed with the
    pose of its trigger and, once its window has passed, the ASAP mean around it."""

    def __init__(self) -> None:
        from services.vision.pipeline import FramePipeline, VisionHistory
        self.pipeline = FramePipeline()
        self.history = VisionHistory()
        self.poses: deque = deque(maxlen=200)
        self.awaiting: deque = deque()

    def on_pose(self, a) -> None:
        from services.vision.pipeline import POSE_MEAN_HALF_NS, mean_pose
        self.poses.append((a.stamp_ns, a.platform_p_mm, a.platform_q_xyzw))
        while self.awaiting and self.awaiting[0] + POSE_MEAN_HALF_NS <= a.stamp_ns:
            stamp = self.awaiting.popleft()
            mean = mean_pose(self.poses, stamp)
            if mean is not None:
                self.history.set_mean_pose(stamp, mean)

    def on_frame(self, stamp_ns: int, left, right, a) -> None:
        res = self.pipeline.process(left, right)
        self.history.add(stamp_ns, res, (a.platform_p_mm, Rotation.from_quat(a.platform_q_xyzw).as_matrix()))
        self.awaiting.append(stamp_ns)


def prepare(scenario: str, seed: int, fidelity: str | None = None, calibration: str | dict = "session",
            pattern_uv_mm=None, sim_overrides: dict | None = None) -> PreparedRig:
    """Calibrate, reconstruct and plan on a fresh World(scenario, seed); the world is left where the
    session's treatment would start."""
    from orchestrator import motion, patterns  # the session's programs and plan, pure modules
    from services.controller.config import DEFAULT_CONFIG

    cpu0 = time.process_time()
    cfg = session_config(calibration)
    # the session's pipeline (`micron session --algorithm`): a calibration dict may name it
    algorithm = str(cfg.get("algorithm", "micron"))
    how = cfg["scenarios"].get(scenario, {"mode": "automated", "tracking": False})
    if how.get("mode", "automated") != "automated":
        raise ValueError(f"scenario {scenario!r} is treated by a simulated person ({how['mode']}), not a policy")
    w = make_world(scenario, seed, fidelity, sim_overrides)
    vis = _Vision()
    recent: deque = deque(maxlen=64)
    w.set_enabled(True)
    w.set_laser_armed(False)

    def tick():
        out = w.step()
        a = out.asap
        recent.append(a)
        vis.on_pose(a)
        if out.frame_due:
            left, right = w.render_pair()
            vis.on_frame(out.stamp_ns, left, right, a)
        return a

    def run(prog, offset_mm):
        start = w.stamp_ns
        a = None
        while True:
            t = (w.stamp_ns - start) * 1e-9
            wp = prog.at(t)
            w.set_goal(wp.tip_mm, wp.rcm_mm, offset_mm)
            a = tick()
            if t >= prog.duration_s:
                return start, a.stamp_ns, a, wp

    first = tick()
    d_lim, above = float(cfg["d_lim_mm"]), float(cfg["rcm_above_tip_mm"])
    tip, axis, rcm = neutral(first, NOMINAL_OFFSET_MM, above)
    scan = motion.calibration_scan(tip, rcm, surface_point_mm=tip + d_lim * axis, **cfg["calibration_scan"])
    s, e, last, _ = run(scan, NOMINAL_OFFSET_MM)
    cal, cal_report = vis.history.calibrate(s, e, 1, algorithm)
    offset = np.asarray(cal.tip_offset_mm, float)
    vis.pipeline.set_calibration(cal.M_left, cal.M_right, offset)

    tip, axis, rcm = neutral(last, offset, above)
    sweep = motion.reconstruction_sweep(tip, rcm, surface_point_mm=tip + d_lim * axis, height_mm=d_lim,
                                        **cfg["reconstruction_sweep"])
    s, e, last, wp = run(sweep, offset)
    surf, rec_report = vis.history.reconstruct(s, e, vis.pipeline, 2, algorithm)
    M_left, M_right = vis.pipeline.M_left.copy(), vis.pipeline.M_right.copy()   # refined on the beam's spots

    tip, axis, rcm = neutral(last, offset, above)
    n = np.asarray(surf.normal, float)
    centre = tip + float(np.dot(surf.point_mm - tip, n) / np.dot(axis, n)) * axis
    zones = [patterns.AvoidanceZone(np.asarray(z["center_uv_mm"], float), float(z["radius_mm"]), z.get("name", "zone"))
             for z in cfg.get("zones", [])]
    pat = patterns.plan(patterns.paper_pattern() if pattern_uv_mm is None else np.asarray(pattern_uv_mm, float), zones)
    frame = patterns.plane_frame(centre, n, surf.axis_u)
    uv = np.asarray(pat.targets_uv_mm, float)
    zuv = np.array([z.center_uv_mm for z in zones], float).reshape(-1, 2)
    know = RigKnowledge(
        M_left=M_left, M_right=M_right, tip_offset_mm=offset.copy(),
        plane_normal=frame.normal.copy(), plane_point_mm=np.asarray(surf.point_mm, float).copy(),
        plane_H=np.asarray(surf.H, float).copy(),
        plan_origin_mm=frame.origin_mm.copy(), plan_axis_u=frame.axis_u.copy(), plan_axis_v=frame.axis_v.copy(),
        targets_uv_mm=uv, targets_mm=frame.to_mm(uv), zones_uv_mm=zuv,
        zones_radius_mm=np.array([z.radius_mm for z in zones], float),
        zones_mm=frame.to_mm(zuv) if len(zuv) else np.zeros((0, 3)),
        rcm_mm=rcm.copy(), neutral_tip_mm=tip.copy(), tool_axis=axis.copy(), d_lim_mm=d_lim,
        depth_tolerance_mm=float(DEFAULT_CONFIG["depth_tolerance_mm"]), tracking=bool(how.get("tracking", False)),
        plan_stamp_ns=int(last.stamp_ns), image_lag_s=float(getattr(cal, "image_lag_s", 0.0)),
        reports={"calibration": {k: v for k, v in cal_report.items() if k != "tip_px"}, "reconstruction": rec_report})
    # the sweep's last goal stays commanded until the treatment's first
    eye_T = np.asarray(w.truth().eye_T, float).copy()
    return PreparedRig(w, know, eye_T, list(recent), np.asarray(wp.tip_mm, float).copy(), np.asarray(wp.rcm_mm, float).copy(),
                       time.process_time() - cpu0)


# what a calibrated rig depends on: the simulator, the vision and controller cores, the session's
# programs and plan, and every config; a change to any of them makes a new cache key
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
_SOURCES = ("hardware_sim", "services/vision", "services/controller", "services/tracker", "orchestrator/motion.py",
            "orchestrator/patterns.py", "configs/scenarios", "configs/session.yaml", "configs/session-quick.yaml",
            "configs/controller.yaml", "protocol/rig.py", "protocol/pattern.py")
_FINGERPRINT: str | None = None


def cache_dir(path: str | os.PathLike | None) -> Path | None:
    """The rig cache directory: `path`, else $MICRON_RIG_CACHE, else none (calibrate in each process)."""
    path = path if path is not None else os.environ.get("MICRON_RIG_CACHE") or None
    return None if path is None else Path(path)


def fingerprint() -> str:
    """A hash of the sources and configs a rig's calibration comes from."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        h = hashlib.sha256()
        for name in _SOURCES:
            top = ROOT / name
            files = [top] if top.is_file() else sorted(top.rglob("*"))
            for f in files:
                if f.parent == HERE and f.name != "rig.py":    # the env's own modules make no rig
                    continue
                if f.is_file() and f.suffix in (".py", ".yaml", ".yml", ".json"):
                    h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
        _FINGERPRINT = h.hexdigest()[:16]
    return _FINGERPRINT


def cached(directory: Path, key: tuple, build) -> PreparedRig:
    """The rig of `key` from `directory`, or `build()` it and store it there. One process builds
    while the others wait on the key's lock; the file appears whole (written aside, then renamed)."""
    directory.mkdir(parents=True, exist_ok=True)
    name = hashlib.sha256(repr((key, fingerprint())).encode()).hexdigest()[:24]
    path = directory / f"rig-{key[0]}-s{key[1]}-{name}.pkl"
    if path.exists():
        with open(path, "rb") as f:
            return pickle.load(f)
    with open(directory / f".{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if path.exists():           # built by the process this one waited for
                with open(path, "rb") as f:
                    return pickle.load(f)
            rig = build()
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                pickle.dump(rig, f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
            return rig
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


__all__ = ["prepare", "cached", "cache_dir", "fingerprint", "RigKnowledge", "PreparedRig", "session_config", "fidelities", "make_world", "neutral"]
