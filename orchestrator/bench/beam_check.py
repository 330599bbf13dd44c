"""Vision's 3D beam position against the simulator's true hit point, from a session's recording.

    python -m orchestrator.bench.beam_check runs/<dir> [runs/<dir> ...]

Per phase of the session: the reconstruction sweep (vision's triangulation with the calibration's
matrices) and the treatment (after the refined calibration and the surface: what the controller
servoed on). The treatment's frames are not among those the matrices were refined with, so its
figure is the one to quote for the accuracy of the per-frame beam (issue 4: <= 20 um rms, clamped).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import protocol
from protocol import messages as m
from services.recorder import reading


def beam_errors_um(path: str | Path, vectors: bool = False) -> dict[str, np.ndarray]:
    """{"sweep": errors, "treatment": errors} in micrometres, one per valid calibrated frame pair.
    Sweep: from the first calibration to the first surface; treatment: after the first surface.
    With `vectors`, each error is its (x, y, z) vector (vision minus truth, ASAP frame) instead."""
    want = {"vision/result": m.VisionResult, "sim/truth/state": m.SimTruth,
            "vision/calibration": m.Calibration, "vision/surface": m.Surface}
    results, truths, cal_ns, surf_ns = [], {}, [], []
    # truth is in scoring's truth.mcap beside the recording (the recorder never hears it)
    for rec in reading.run_messages(path, topics=lambda t: any(t.endswith(k) for k in want)):
        rel = next(k for k in want if rec.topic.endswith(k))
        if rel == "vision/result":
            results.append((rec.log_time_ns, protocol.decode(rec.data, m.VisionResult, rec.topic)))
        elif rel == "sim/truth/state":
            t = protocol.decode(rec.data, m.SimTruth, rec.topic)
            truths[t.stamp_ns] = t
        elif rel == "vision/calibration":
            cal_ns.append(rec.log_time_ns)
        else:
            surf_ns.append(rec.log_time_ns)
    if not cal_ns or not surf_ns:
        raise SystemExit(f"{path}: no calibration or no surface in the recording")
    if not truths:
        raise SystemExit(f"{path}: no simulator truth beside the recording ({reading.truth_file(path).name}, "
                         f"kept by the scoring service)")
    # the first calibration is the scan's; the first surface comes with the refined matrices
    # (published just before it); both may be republished later
    sweep_from, first_surf = min(cal_ns), min(surf_ns)
    out: dict[str, list] = {"sweep": [], "treatment": []}
    for t_ns, v in results:
        truth = truths.get(v.stamp_ns)
        if truth is None or not (v.beam_valid and v.calibrated):
            continue
        d = (np.asarray(v.beam_mm, float) - np.asarray(truth.beam_mm, float)) * 1e3
        err = d if vectors else float(np.linalg.norm(d))
        if sweep_from < t_ns < first_surf:
            out["sweep"].append(err)
        elif t_ns > first_surf:
            out["treatment"].append(err)
    return {k: np.array(v) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m orchestrator.bench.beam_check", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (with session.mcap) or .mcap files")
    args = ap.parse_args(argv)
    for run in args.runs:
        path = run / "session.mcap" if run.is_dir() else run
        errs = beam_errors_um(path, vectors=True)
        # the median vector is the calibration's shift, which every burn inherits; the rms also counts
        # frames taken while the beam moved (a frame shows the scene a few ms before its stamp)
        parts = [f"{k} {np.sqrt(np.mean(np.sum(e ** 2, axis=1))):.1f} um rms over {len(e)}, median "
                 f"({', '.join(f'{c:+.0f}' for c in np.median(e, axis=0))}) um" if len(e) else f"{k}: no frames"
                 for k, e in errs.items()]
        print(f"{run}: beam 3D vs truth: " + "; ".join(parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
