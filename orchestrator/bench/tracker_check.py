"""Tracker accuracy against the simulated eye's true pose.

    python -m orchestrator.bench.tracker_check --seed 1 --duration-s 30       # offline: simulator + tracker core
    python -m orchestrator.bench.tracker_check --session runs/<dir>           # a session's run folder

Offline: the phantom world runs with the hand holding the probe near neutral (tremor and drift), the
laser firing every `--fire-every-s` (so there are flashes and burns), and the tracker core sees every
left frame. The geometry is the true cameras and a plane fitted to the sphere around the aim point
(the vision service's job in a session). A plan is made `--plan-at-s` in, with the paper's 32
targets on that plane.

Session: the recorder's file of a real session holds the tracker's published poses and the plan,
scoring's truth.mcap beside it the truth at every trigger; nothing is re-run.

Figures (printed):
- 2D: the tracker's motion of the left image since the plan, TR_2d^k (TR_2d^plan)^-1, against the
  true one: the least-squares rigid fit of where the eye's surface points seen on a grid over the
  image moved, as (x, y, theta) about the image centre. RMS of the translation error (px) and of the
  angle error (deg). Offline also against the map frame (the tracker's first frame).
- 3D: every planned target moved by T_3d against the same target moved by the true eye motion since
  the plan, RMS (um) over frames x targets (all frames after the plan, and the healthy ones).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from services.tracker.localise import pose_from_matrix, pose_matrix, rigid_fit_2d

GRID_MARGIN_PX = 60.0


class TruthGeometry:
    """What truth says about the left image: the fixed world points its pixels see on the sphere."""

    def __init__(self, M_left: np.ndarray, centre_mm: np.ndarray, radius_mm: float, size_px=(800, 600),
                 step_px: float = 40.0):
        self.M = np.asarray(M_left, float)
        w, h = size_px
        uu, vv = np.meshgrid(np.arange(GRID_MARGIN_PX, w - GRID_MARGIN_PX + 1, step_px),
                             np.arange(GRID_MARGIN_PX, h - GRID_MARGIN_PX + 1, step_px))
        self.pix = np.column_stack([uu.ravel(), vv.ravel()])
        self.centre_px = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        C, rays = _rays(self.M, self.pix)
        oc = C - centre_mm
        b = rays @ oc
        s = -b + np.sqrt(b * b - (oc @ oc - radius_mm ** 2))  # the far wall: what the camera sees
        self.X = C + rays * s[:, None]

    def project(self, X: np.ndarray) -> np.ndarray:
        x = X @ self.M[:, :3].T + self.M[:, 3]
        return x[:, :2] / x[:, 2:3]

    def motion_2d(self, T_eye: np.ndarray) -> np.ndarray:
        """True TR (3x3) of the image under the eye motion T_eye (4x4, ASAP) from the grid's time."""
        Xk = self.X @ T_eye[:3, :3].T + T_eye[:3, 3]
        return rigid_fit_2d(self.pix, self.project(Xk))


def _rays(M: np.ndarray, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A, b = M[:, :3], M[:, 3]
    C = -np.linalg.solve(A, b)
    d = np.column_stack([pix, np.ones(len(pix))]) @ np.linalg.inv(A).T
    return C, d / np.linalg.norm(d, axis=1, keepdims=True)


def pose_error(est_TR: np.ndarray, true_TR: np.ndarray, centre_px: np.ndarray) -> tuple[float, float]:
    e = pose_from_matrix(est_TR, centre_px) - pose_from_matrix(true_TR, centre_px)
    return float(math.hypot(e[0], e[1])), float(abs(e[2]))


def target_errors_um(T_est: np.ndarray, T_true: np.ndarray, targets_mm: np.ndarray) -> np.ndarray:
    a = targets_mm @ T_est[:3, :3].T + T_est[:3, 3]
    b = targets_mm @ T_true[:3, :3].T + T_true[:3, 3]
    return np.linalg.norm(a - b, axis=1) * 1e3


def target_error_parts_um(T_est: np.ndarray, T_true: np.ndarray,
                          targets_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(along the surface, along its normal) parts of the target errors: the plane-bound lift of
    eqs. 6-10 cannot see the surface tilt a rotation about the sphere's centre brings."""
    a = targets_mm @ T_est[:3, :3].T + T_est[:3, 3]
    b = targets_mm @ T_true[:3, :3].T + T_true[:3, 3]
    n = np.linalg.svd(targets_mm - targets_mm.mean(0))[2][-1]
    d = a - b
    dn = d @ n
    return np.linalg.norm(d - dn[:, None] * n, axis=1) * 1e3, np.abs(dn) * 1e3


def summarise(rows: list[dict], plan_index: int) -> dict:
    after = [r for r in rows[plan_index:]]
    healthy = [r for r in after if r["healthy"]]
    def rms(vals):
        v = np.asarray(vals, float)
        return float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan")
    out = {
        "frames": len(rows), "frames_after_plan": len(after), "healthy_after_plan": len(healthy),
        "lost_frames": sum(r["lost"] for r in rows),
        "2d_rms_px": rms([r["e2d_px"] for r in after]),
        "2d_rms_deg": math.degrees(rms([r["e2d_rad"] for r in after])),
        "2d_max_px": float(max((r["e2d_px"] for r in after), default=float("nan"))),
        "3d_rms_um": rms(np.concatenate([r["e3d_um"] for r in after])) if after else float("nan"),
        "3d_rms_um_healthy": rms(np.concatenate([r["e3d_um"] for r in healthy])) if healthy else float("nan"),
        "3d_max_um_healthy": float(max((r["e3d_um"].max() for r in healthy), default=float("nan"))),
        "3d_rms_um_along_surface": rms(np.concatenate([r["e3d_t_um"] for r in after])) if after else float("nan"),
        "3d_rms_um_along_normal": rms(np.concatenate([r["e3d_n_um"] for r in after])) if after else float("nan"),
        "true_motion_max_um": float(max((r["true_um"] for r in after), default=float("nan"))),
    }
    if rows and "e2d_map_px" in rows[0]:
        out["2d_map_rms_px"] = rms([r["e2d_map_px"] for r in rows])
        out["2d_map_rms_deg"] = math.degrees(rms([r["e2d_map_rad"] for r in rows]))
    if rows and "processing_ms" in rows[0]:
        out["processing_median_ms"] = float(np.median([r["processing_ms"] for r in rows]))
    return out


# ------------------------------------------------------------------------------------ offline


def offline(seed: int, duration_s: float, plan_at_s: float, fire_every_s: float, scenario: str = "phantom") -> dict:
    from hardware_sim.world import World
    from orchestrator.patterns import paper_pattern, plane_frame
    from services.tracker.tracker import Tracker
    from services.geometry.plane import fit_plane, plane_homography

    w = World.from_scenario(scenario, seed=seed)
    tr0 = w.truth()
    aim = w.aim_point_mm
    # the plane the vision service would fit: sphere points on a 4 mm disc round the aim point
    g = np.stack(np.meshgrid(np.linspace(-2, 2, 17), np.linspace(-2, 2, 17)), -1).reshape(-1, 2)
    g = g[np.hypot(g[:, 0], g[:, 1]) <= 2.0]
    r, c = w.eye.radius_mm, w.eye.centre_w
    pts = np.column_stack([aim[0] + g[:, 0], aim[1] + g[:, 1],
                           c[2] - np.sqrt(r * r - (aim[0] + g[:, 0] - c[0]) ** 2 - (aim[1] + g[:, 1] - c[1]) ** 2)])
    plane = fit_plane(pts, threshold_mm=0.2)
    H = plane_homography(tr0.M_left, tr0.M_right, plane)
    targets = plane_frame(plane.intersect_ray_mm(aim + [0, 0, 10], np.array([0, 0, -1.0])), plane.normal,
                          plane.axis_u).to_mm(paper_pattern().targets_uv_mm)
    tracker = Tracker()
    tracker.set_calibration(tr0.M_left, tr0.M_right)
    tracker.add_surface(1, H)
    truth = TruthGeometry(tr0.M_left, c, r)
    w.set_laser_armed(True)
    rows: list[dict] = []
    T_eye0 = T_plan_eye = TR_plan_est = None
    last = None                       # (eye_T, pose_2d) of the latest frame
    plan_index = None
    next_fire = fire_every_s
    while w.t_s < duration_s:
        out = w.step()
        if fire_every_s > 0 and w.t_s >= next_fire:
            w.request_fire()
            next_fire += fire_every_s
        if plan_index is None and last is not None and w.t_s >= plan_at_s:
            # the plan: its reference is the latest frame at or before it, for the tracker and for truth
            tracker.set_reference(out.stamp_ns, surface_id=1)
            T_plan_eye, TR_plan_est = last[0], pose_matrix(last[1], truth.centre_px)
            plan_index = len(rows)
        if not out.frame_due:
            continue
        left, _ = w.render_pair()
        tt = w.truth()
        if T_eye0 is None:
            T_eye0 = tt.eye_T
        t0 = time.perf_counter_ns()
        res = tracker.process(left, out.stamp_ns, out.frame_index)
        ms = (time.perf_counter_ns() - t0) / 1e6
        last = (tt.eye_T, res.pose_2d)
        row = {"stamp_ns": out.stamp_ns, "healthy": res.healthy, "lost": res.lost, "quality": res.quality,
               "processing_ms": ms, "state": res.state}
        TR = pose_matrix(res.pose_2d, truth.centre_px)
        row["e2d_map_px"], row["e2d_map_rad"] = pose_error(TR, truth.motion_2d(tt.eye_T @ np.linalg.inv(T_eye0)),
                                                           truth.centre_px)
        if plan_index is not None:
            T_true = tt.eye_T @ np.linalg.inv(T_plan_eye)
            row["e2d_px"], row["e2d_rad"] = pose_error(TR @ np.linalg.inv(TR_plan_est), truth.motion_2d(T_true),
                                                       truth.centre_px)
            row["e3d_um"] = target_errors_um(res.T_3d, T_true, targets)
            row["e3d_t_um"], row["e3d_n_um"] = target_error_parts_um(res.T_3d, T_true, targets)
            row["true_um"] = float(target_errors_um(np.eye(4), T_true, targets).max())
        rows.append(row)
    return {"seed": seed, "duration_s": duration_s, "mode": "offline", **summarise(rows, plan_index or 0)}


# ------------------------------------------------------------------------------------ session


def session(run_dir: Path, scenario: str = "phantom") -> dict:
    import protocol
    from hardware_sim.params import load_scenario, sim_params
    from protocol import messages as m
    from services.recorder import reading

    path = run_dir / "session.mcap" if run_dir.is_dir() else run_dir
    want = {"tracker/pose": m.TrackerPose, "sim/truth/state": m.SimTruth, "session/plan": m.Plan}
    poses, truths, plan = {}, {}, None
    # truth is in scoring's truth.mcap beside the recording (the recorder never hears it)
    for rec in reading.run_messages(path, topics=lambda t: any(t.endswith(k) for k in want)):
        rel = next(k for k in want if rec.topic.endswith(k))
        msg = protocol.decode(rec.data, want[rel], rec.topic)
        if rel == "tracker/pose":
            poses[msg.stamp_ns] = msg
        elif rel == "sim/truth/state":
            truths[msg.stamp_ns] = msg
        else:
            plan = msg  # the last plan of the file
    if plan is None:
        raise SystemExit(f"{path}: no session/plan in the recording")
    if not truths:
        raise SystemExit(f"{path}: no simulator truth beside the recording ({reading.truth_file(path).name}, "
                         "kept by the scoring service)")
    p = sim_params(load_scenario(scenario))
    radius = p.eye.sphere_radius_mm
    centre = np.asarray(p.eye.origin_mm, float) + np.array([0.0, 0.0, radius])  # the sphere at rest
    stamps = sorted(s for s in truths if s in poses)
    ref = max((s for s in stamps if s <= plan.stamp_ns), default=None)
    if ref is None:
        raise SystemExit("no tracked frame at or before the plan")
    targets = np.array([t.p_mm for t in plan.targets])
    truth = TruthGeometry(truths[ref].M_left, centre, radius)
    TR_ref = pose_matrix(poses[ref].pose_2d, truth.centre_px)
    T_ref_eye = truths[ref].eye_T
    rows = []
    for s in [s for s in stamps if s >= ref]:
        tp, tt = poses[s], truths[s]
        T_true = tt.eye_T @ np.linalg.inv(T_ref_eye)
        rel_est = pose_matrix(tp.pose_2d, truth.centre_px) @ np.linalg.inv(TR_ref)
        e_px, e_rad = pose_error(rel_est, truth.motion_2d(T_true), truth.centre_px)
        rows.append({"stamp_ns": s, "healthy": tp.healthy, "lost": tp.lost, "e2d_px": e_px, "e2d_rad": e_rad,
                     "e3d_um": target_errors_um(tp.T_3d, T_true, targets),
                     **dict(zip(("e3d_t_um", "e3d_n_um"), target_error_parts_um(tp.T_3d, T_true, targets))),
                     "true_um": float(target_errors_um(np.eye(4), T_true, targets).max()),
                     "processing_ms": tp.processing_ns / 1e6})
    return {"session": str(path), "mode": "session", **summarise(rows, 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m orchestrator.bench.tracker_check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--session", type=Path, help="a session's run folder (or its session.mcap)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration-s", type=float, default=30.0)
    ap.add_argument("--plan-at-s", type=float, default=3.0)
    ap.add_argument("--fire-every-s", type=float, default=0.7)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = session(a.session) if a.session else offline(a.seed, a.duration_s, a.plan_at_s, a.fire_every_s)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:>22}: {v:.3f}" if isinstance(v, float) else f"{k:>22}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
