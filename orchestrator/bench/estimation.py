"""What the software estimates of a simulated rig, against the truth it must not read: tool offset,
beam direction, plane, and the beam spot from geometry and from vision (`micron bench estimate`).

No router, no processes: the session's own calibration scan and reconstruction sweep run on an
in-process World (hardware_sim.envs.rig.prepare, the session's motion programs and vision core),
then a validation scan of `probe` held poses around the plan (tip at d_lim above the surface, the
probe through the plan's RCM) compares, on each frame:

- tip_um: the tip from the ASAP pose and the calibrated offset, against the true tip;
- geo_um: the beam spot the controller predicts from the pose (the ray along its beam direction
  meeting its plane), against the true hit, along the surface;
- vision_um: the beam triangulated from the detections with the final matrices, against the true hit;
- height_um: the true hit's height over the software's plane (the plane's error where it is used);
- cal_um, cal_shift_um: the same detections triangulated with the final matrices and with the true
  cameras, along the surface: the calibration's own error, without the detector's. Its median vector
  is the shift the plan and the servo share, so every burn lands about that far from its target
  (docs/fidelity.md, "The calibration's shift"). vision_um's mean also counts frames the platform has
  not settled on, where the beam is found where it was a few ms before.

One row per fidelity spec (`realistic`, `ideal`, `realistic-<effect>` ...) and seed: it says which
effect costs what, in seconds instead of a session's minutes.
"""
from __future__ import annotations

import math
import time

import numpy as np


def _angle_deg(a, b) -> float:
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(abs(a @ b), -1.0, 1.0))))


def _tangential(d, n) -> np.ndarray:
    d = np.asarray(d, float)
    return d - np.outer(d @ n, n)


def evaluate(scenario: str = "clamped", seed: int = 1, fidelity: str = "realistic", calibration: str = "quick",
             probe: int = 24, settle_ticks: int = 120, algorithm: str = "micron",
             sim_overrides: dict | None = None) -> dict:
    from scipy.spatial.transform import Rotation

    from hardware_sim.envs import rig as rig_mod
    from orchestrator.bench.simdata import settle
    from services.controller.servo import beam_from_pose
    from services.geometry.camera import triangulate
    from services.vision.pipeline import FramePipeline

    cpu0 = time.process_time()
    prep = rig_mod.prepare(scenario, seed, fidelity, calibration if algorithm == "micron"
                           else {**rig_mod.session_config(calibration), "algorithm": algorithm},
                           sim_overrides=sim_overrides)
    k = prep.knowledge
    w = prep.world
    truth = w.truth()
    true_off = np.asarray(truth.tip_offset_mm, float)
    beam_axis_p = getattr(k, "beam_axis_p", None)
    est_axis = (np.asarray(beam_axis_p, float) if beam_axis_p is not None
                else k.tip_offset_mm / np.linalg.norm(k.tip_offset_mm))
    true_axis = np.asarray(w.tool.beam_axis, float)     # truth: the bench may read it
    n_est = np.asarray(k.plane_normal, float)
    surf = truth.surface
    n_true = np.asarray(surf.get("normal", n_est), float)

    vision = FramePipeline()
    vision.set_calibration(k.M_left, k.M_right, k.tip_offset_mm)
    rng = np.random.default_rng(10_000 + seed)
    rows = {"tip_um": [], "geo_um": [], "vision_um": [], "height_um": [], "geo_vec": [], "vision_vec": [], "cal_vec": []}
    plane = (n_est, k.plane_point_mm)
    rcm = k.rcm_mm
    for _ in range(probe):
        r = 1.5 * math.sqrt(rng.uniform()) if probe > 1 else 0.0
        a = rng.uniform(0, 2 * math.pi)
        target = k.plan_origin_mm + r * (math.cos(a) * k.plan_axis_u + math.sin(a) * k.plan_axis_v)
        d = (rcm - target) / np.linalg.norm(rcm - target)
        tip = target + k.d_lim_mm * d
        w.set_goal(tip, rcm, k.tip_offset_mm)
        out = settle(w, settle_ticks)
        t = w.truth()
        if t.beam_hit_mm is None:
            continue
        left, right = w.render_pair()
        res = vision.process(left, right)
        a_s = out.asap
        p = np.asarray(a_s.platform_p_mm, float)
        R = Rotation.from_quat(a_s.platform_q_xyzw).as_matrix()
        hit = np.asarray(t.beam_hit_mm, float)
        rows["tip_um"].append(np.linalg.norm(p + R @ k.tip_offset_mm - t.tip_mm) * 1e3)
        tip_est = p + R @ k.tip_offset_mm
        ray = R @ est_axis
        s = float(n_est @ (k.plane_point_mm - tip_est)) / float(n_est @ ray)
        geo = tip_est + s * ray if beam_axis_p is not None else beam_from_pose(p, R, k.tip_offset_mm, plane)
        if geo is not None:
            g = _tangential(geo - hit, n_true)[0]
            rows["geo_um"].append(np.linalg.norm(g) * 1e3)
            rows["geo_vec"].append(g * 1e3)
        if res.beam_valid:
            v = triangulate(k.M_left, k.M_right, res.beam_left_px[None], res.beam_right_px[None])[0]
            vt = _tangential(v - hit, n_true)[0]
            rows["vision_um"].append(np.linalg.norm(vt) * 1e3)
            rows["vision_vec"].append(vt * 1e3)
            # the same detections through the true cameras: what is left is the calibration's own error
            # at this spot, free of the detector's (a frame still moving, a beam found off its spot)
            v_true = triangulate(t.M_left, t.M_right, res.beam_left_px[None], res.beam_right_px[None])[0]
            rows["cal_vec"].append(_tangential(v - v_true, n_true)[0] * 1e3)
        rows["height_um"].append(float((hit - k.plane_point_mm) @ n_est) * 1e3)

    def stats(x):
        x = np.asarray(x, float)
        return {"mean": float(np.mean(x)), "max": float(np.max(x))} if len(x) else {"mean": None, "max": None}

    cal = k.reports.get("calibration", {})
    rec = k.reports.get("reconstruction", {})
    out = {
        "scenario": scenario, "seed": seed, "fidelity": fidelity, "calibration": calibration, "algorithm": algorithm,
        "sim": sim_overrides or {},
        "offset_err_mm": (k.tip_offset_mm - true_off).tolist(),
        "offset_err_um": float(np.linalg.norm(k.tip_offset_mm - true_off) * 1e3),
        "beam_axis_err_deg": _angle_deg(est_axis, true_axis),
        "chord_vs_beam_deg": _angle_deg(true_off, true_axis),
        "plane_tilt_err_deg": _angle_deg(n_est, n_true),
        "reprojection_px": cal.get("reprojection_px"),
        "cal_inliers": f"{cal.get('inliers')}/{cal.get('samples')}",
        "plane_inliers": f"{rec.get('inliers')}/{rec.get('samples')}",
        "plane_rms_um": rec.get("rms_um"),
        "tip_um": stats(rows["tip_um"]), "geo_um": stats(rows["geo_um"]), "vision_um": stats(rows["vision_um"]),
        "height_um": stats(np.abs(rows["height_um"])), "height_mean_um": float(np.mean(rows["height_um"])),
        "vision_bias_um": np.mean(rows["vision_vec"], axis=0).tolist() if rows["vision_vec"] else None,
        # the calibration's tangential error at the beam's spots on the surface: its median vector (the
        # shift the plan and the servo share, which lands every burn that far off) and its mean size
        "cal_shift_um": np.median(rows["cal_vec"], axis=0).tolist() if rows["cal_vec"] else None,
        "cal_um": stats(np.linalg.norm(rows["cal_vec"], axis=1)) if rows["cal_vec"] else stats([]),
        "geo_bias_um": np.mean(rows["geo_vec"], axis=0).tolist() if rows["geo_vec"] else None,
        "frames": len(rows["tip_um"]), "cpu_s": time.process_time() - cpu0,
    }
    return out


def parse_sim_overrides(items) -> dict:
    """`--sim a.b.c=VALUE ...` as the nested dict merged into the scenario's `sim:` (VALUE read as YAML)."""
    import yaml
    out: dict = {}
    for item in items or ():
        key, eq, value = str(item).partition("=")
        parts = key.strip().split(".")
        if not eq or not all(parts):
            raise ValueError(f"--sim {item!r}: expected KEY.PATH=VALUE, e.g. realism.cockle.amplitude_um=10")
        node = out
        for k in parts[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ValueError(f"--sim {item!r}: {k!r} is given both a value and sub-keys")
        node[parts[-1]] = yaml.safe_load(value)
    return out


def _norm(v) -> float | None:
    return None if v is None else float(np.linalg.norm(v))


def _flat(d: dict, prefix: str = "") -> list[str]:
    return [x for k, v in d.items() for x in (_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}={v}"])]


def row_text(r: dict) -> str:
    f = lambda v: "  -  " if v is None else f"{v:6.1f}"  # noqa: E731
    label = " ".join([r["fidelity"]] + _flat(r.get("sim") or {}))
    return (f"{label:<32} {r.get('algorithm', 'micron'):<6} seed {r['seed']:2d}  offset {r['offset_err_um']:6.1f} um  "
            f"axis {r['beam_axis_err_deg']:.2f} deg  plane {r['plane_tilt_err_deg']:.2f} deg "
            f"(height {r['height_mean_um']:+6.1f} um)  tip {f(r['tip_um']['mean'])}  geo {f(r['geo_um']['mean'])}  "
            f"vision {f(r['vision_um']['mean'])} um (max {f(r['vision_um']['max'])})  "
            f"calibration {f((r.get('cal_um') or {}).get('mean'))} um (shift {f(_norm(r.get('cal_shift_um')))})  "
            f"cal {r['cal_inliers']} px {r['reprojection_px']}  cpu {r['cpu_s']:.0f} s")


def spec(text: str) -> str:
    """A fidelity spec; `only-<effect>[-<effect>]` is the realistic rig with every other effect off."""
    from hardware_sim.fidelity import EFFECTS
    if not text.startswith("only-"):
        return text
    keep = set(text.split("-")[1:])
    return "-".join(["realistic"] + [e for e in EFFECTS if e not in keep])


def add_args(p) -> None:
    p.add_argument("--scenario", default="clamped")
    p.add_argument("--fidelity", nargs="+", default=["realistic"],
                   help="specs: realistic, ideal, realistic-<effect>..., or only-<effect> (every other effect off)")
    p.add_argument("--seeds", default="1", help="a seed or a range, 1-10")
    p.add_argument("--calibration", default="quick", help="session (configs/session.yaml) or quick")
    p.add_argument("--probe", type=int, default=24, help="validation frames after the plan")
    p.add_argument("--algorithm", nargs="+", default=["micron"], choices=("micron", "paper"),
                   help="the pipelines whose calibration and plane to evaluate (docs/paper-baseline.md)")
    p.add_argument("--sim", nargs="+", default=[], metavar="KEY=VALUE",
                   help="world parameters under the scenario's sim: for every row, e.g. "
                        "realism.asap_field_error.amplitude_um=5 (the bench varies the world; the software never sees it)")
    p.add_argument("--json", default=None)


def run(a) -> int:
    import json
    lo, _, hi = a.seeds.partition("-")
    overrides = parse_sim_overrides(a.sim)
    rows = []
    for fid in a.fidelity:
        fid = spec(fid)
        for s in range(int(lo), int(hi or lo) + 1):
            for algorithm in a.algorithm:
                r = evaluate(a.scenario, s, fid, a.calibration, a.probe, algorithm=algorithm, sim_overrides=overrides)
                rows.append(r)
                print(row_text(r), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0


def register(verbs) -> None:
    p = verbs.add_parser("estimate", help="the software's calibration, plane and beam estimates against the "
                                          "simulator's truth, in-process (no router), per fidelity spec")
    add_args(p)
    p.set_defaults(func=run)


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_args(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())


# ------------------------------------------------------------------------------------------------
# The calibration scan alone, with the truth of every frame: which error enters where.

def scan_data(scenario: str = "clamped", seed: int = 1, fidelity: str = "realistic", calibration: str = "quick") -> dict:
    """Run the session's calibration scan on an in-process World; keep vision's history and, per
    frame, the true tip the frame shows, the true platform pose at its stamp and the true cameras."""
    from hardware_sim.envs import rig as rig_mod
    from orchestrator import motion

    cfg = rig_mod.session_config(calibration)
    w = rig_mod.make_world(scenario, seed, fidelity)
    vis = rig_mod._Vision()
    w.set_enabled(True)
    w.set_laser_armed(False)
    truth = {}

    def tick():
        out = w.step()
        a = out.asap
        vis.on_pose(a)
        if out.frame_due:
            fs = w.frame_state()
            t = w.truth()
            truth[out.stamp_ns] = {"tip_shown_mm": np.array(fs.tip_mm), "tip_mm": t.tip_mm.copy(),
                                   "p_mm": t.platform_p_mm.copy(), "R": t.platform_R.copy()}
            left, right = w.render_pair()
            vis.on_frame(out.stamp_ns, left, right, a)
        return a

    first = tick()
    d_lim, above = float(cfg["d_lim_mm"]), float(cfg["rcm_above_tip_mm"])
    tip, axis, rcm = rig_mod.neutral(first, rig_mod.NOMINAL_OFFSET_MM, above)
    prog = motion.calibration_scan(tip, rcm, surface_point_mm=tip + d_lim * axis, **cfg["calibration_scan"])
    start = w.stamp_ns
    while True:
        t = (w.stamp_ns - start) * 1e-9
        wp = prog.at(t)
        w.set_goal(wp.tip_mm, wp.rcm_mm, rig_mod.NOMINAL_OFFSET_MM)
        a = tick()
        if t >= prog.duration_s:
            break
    for _ in range(30):
        tick()        # the last frames' pose windows
    return {"history": vis.history, "start_ns": start, "end_ns": a.stamp_ns, "truth": truth,
            "true_offset_mm": w.tool.offset_mm.copy(), "true_beam_axis": w.tool.beam_axis.copy(),
            "world": w}


def scan_report(d: dict) -> dict:
    """The calibration on the scan, and the errors entering it, against the truth."""
    hist = d["history"]
    cal, rep = hist.calibrate(d["start_ns"], d["end_ns"], 1)
    stamps = rep["tip_px"]["stamp_ns"]
    w = d["world"]
    det, lag = [], []
    for k, st in enumerate(stamps):
        t = d["truth"][st]
        for ci, side in enumerate(("left", "right")):
            det.append(np.asarray(rep["tip_px"][side][k]) - w.image_px(ci, t["tip_shown_mm"])[0])
        pose = hist.mean_poses.get(st)
        if pose is not None:
            lag.append(np.linalg.norm(pose[0] + pose[1] @ d["true_offset_mm"] - t["tip_shown_mm"]) * 1e3)
    det = np.array(det)
    off = np.asarray(cal.tip_offset_mm)
    axes = np.array([pose[1][:, 2] for pose in hist.mean_poses.values()])
    mean_axis = axes.mean(axis=0) / np.linalg.norm(axes.mean(axis=0))
    tilt = np.degrees(np.arccos(np.clip(axes @ mean_axis, -1, 1)))
    return {"offset_err_mm": (off - d["true_offset_mm"]).round(4).tolist(),
            "offset_std_mm": np.round(rep["offset_std_mm"], 4).tolist(),
            "image_lag_ms": rep.get("image_lag_ms"), "reprojection_px": rep["reprojection_px"], "inliers": f"{rep['inliers']}/{rep['samples']}",
            "det_bias_px": det.mean(axis=0).round(3).tolist(), "det_rms_px": float(np.sqrt((det ** 2).sum(1).mean())),
            "tilt_deg": {"rms": float(np.sqrt(np.mean(tilt ** 2))), "max": float(tilt.max())},
            "pose_tip_err_um": {"mean": float(np.mean(lag)), "max": float(np.max(lag))}}
