"""`micron calibrate`: the calibration and the reconstruction with the real processes, against truth."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from orchestrator.cli.session import add_session_args, run_session


def calibrate(args: argparse.Namespace) -> tuple[int, dict | None]:
    # imported here: `micron` registers this verb at every start, and these pull in SciPy
    import numpy as np

    from orchestrator import patterns
    from orchestrator.bench.calibration_check import TruthWatch, evaluate, tip_detector_error_px
    args.until = "reconstruct"
    args.threshold_um, args.rate_hz, args.pattern = 100.0, 1.0, None
    watch = TruthWatch(None)   # listens while the session runs (run_session opens and closes it)
    code, _ = run_session(args, watch=watch)
    if code != 0:
        return code, None
    out = Path(args.out_resolved)
    session = json.loads((out / "session.json").read_text())
    vision_cal = json.loads((out / "calibration.json").read_text())
    plane = session["plane"]
    pattern = patterns.paper_pattern().targets_uv_mm
    result = evaluate(vision_cal, plane, watch.latest(), pattern, np.asarray(plane["pattern_centre_mm"]))
    # the sweep's frames, triangulated with the final (refined) matrices that treatment would use
    beam = watch.beam_errors_um(np.asarray(vision_cal["M_left"]), np.asarray(vision_cal["M_right"]))
    detector = tip_detector_error_px(session["calibration"].get("tip_px"), watch)
    result.update({
        "reprojection_px": {"before": vision_cal["reprojection_before_px"], "after": vision_cal["reprojection_after_px"]},
        "M_left": vision_cal["M_left"], "M_right": vision_cal["M_right"], "H": plane["H"],
        "beam_3d_rms_um": float(np.sqrt(np.mean(beam ** 2))) if beam.size else None, "beam_frames": int(beam.size),
        "scenario": args.scenario, "fidelity": session.get("fidelity"),
        "algorithm": session.get("algorithm", vision_cal.get("algorithm", "micron")), "seed": args.seed, "tip_detector_px": detector,
        "refined_tip_reprojection_px": plane.get("refined_tip_reprojection_px"),
    })
    result["plane"].update(inliers=plane.get("inliers"), samples=plane.get("samples"), rms_um=plane.get("rms_um"))
    # one file: vision's own calibration (loadable without recalibrating) plus the figures against truth
    (out / "calibration.json").write_text(json.dumps({**vision_cal, **result}, indent=2))
    return 0, result


def report(r: dict) -> str:
    t = r["truth"]["tip_offset_mm"]
    o = r["tip_offset_mm"]
    p = r["plane"]
    return "\n".join([
        f"calibration  scenario {r['scenario']} ({r.get('fidelity')} rig, {r.get('algorithm', 'micron')} algorithm) seed {r['seed']}",
        f"  reprojection error   before {r['reprojection_px']['before']:.3f} px   after {r['reprojection_px']['after']:.3f} px",
        (f"  tip detector         {r['tip_detector_px']['mean_px']:.3f} px mean vs the true tip "
         f"(spread u, v: {r['tip_detector_px']['std_uv_px'][0]:.3f}, {r['tip_detector_px']['std_uv_px'][1]:.3f} px;"
         f" after/detector = {r['reprojection_px']['after'] / r['tip_detector_px']['mean_px']:.2f})"
         if r.get("tip_detector_px") else "  tip detector         not measured (no truth at the scan's frames)"),
        f"  tip offset (mm)      recovered ({o[0]:+.4f}, {o[1]:+.4f}, {o[2]:.4f})   truth ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:.4f})",
        f"  tip offset error     {r['tip_offset_error_um']:.1f} um  (x, y, z: "
        + ", ".join(f"{v:+.1f}" for v in r["tip_offset_error_xyz_um"]) + " um)",
        f"  plane                normal error {p['normal_error_deg']:.3f} deg   depth error at the pattern "
        f"{p['depth_error_um']:.1f} um max, {p['depth_error_rms_um']:.1f} um rms   ({p['inliers']}/{p['samples']} inliers)",
        (f"  matrices refined     with the sweep's beam spots on the probe's ray; the tips reproject to "
         f"{r['refined_tip_reprojection_px']:.3f} px with them" if r.get("refined_tip_reprojection_px") is not None
         else "  matrices refined     no (" + ("the paper's algorithm refines nothing" if r.get("algorithm") == "paper"
                                               else "a loaded calibration, or no poses") + ")"),
        f"  beam 3D vs truth     {r['beam_3d_rms_um']:.1f} um rms over {r['beam_frames']} frame pairs"
        " (the sweep's detections, final matrices)"
        if r["beam_3d_rms_um"] is not None else "  beam 3D vs truth     no calibrated frames",
    ])


def cmd_calibrate(args: argparse.Namespace) -> int:
    code, result = calibrate(args)
    if result is not None:
        print(report(result))
        print(f"calibrate: wrote {Path(args.out_resolved) / 'calibration.json'}")
    return code


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="calibrate and reconstruct with the real processes; compare with truth")
    add_session_args(p)
    p.set_defaults(func=cmd_calibrate)
