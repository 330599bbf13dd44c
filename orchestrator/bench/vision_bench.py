"""Per-pair vision time: beam and tip in both images plus triangulation, on rendered frames.

    python -m orchestrator.bench.vision_bench [--pairs 60] [--scenario clamped] [--seed 1] [--synthetic]

Frames come from hardware_sim (a smooth sweep, one frame period apart: the tip moves a little
between frames, so the detector tracks from its previous detections as it would live); --synthetic uses the vision tests'
own renderer instead. Frames are rendered first, then processed in order several times; prints the
median and 90th percentile per pair of wall time and of this process's CPU time (the target is a
median of 3 ms or less on the 2-core machine) and, on hardware_sim frames, how far the beam and the
tip found are from the simulator's truth (mean Euclidean px; the tip with each camera's end-cap
aspect, as the calibration uses it), so a faster detector is seen to be no worse.

It times what the vision service runs, FramePipeline. OpenCV runs on one thread, as in the vision
service (--threads to change it).
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from services.vision.tip import end_aspect_for_axis, tip_px_with_aspect
from services.geometry.camera import camera_centre_mm, project
from services.vision.pipeline import FramePipeline


def _pipeline(M_l, M_r) -> FramePipeline:
    p = FramePipeline()
    p.set_calibration(M_l, M_r)
    return p


def _sim_frames(n: int, scenario: str, seed: int):
    from hardware_sim.world import World
    from orchestrator.bench.simdata import scan
    world = World.from_scenario(scenario, seed=seed)
    # One frame period apart: the tip moves between frames as it would while scanning.
    frames, truths = [], []
    for s in scan(n, seed=seed, world=world, settle_ticks=34, path="sweep"):
        frames.append((s.left, s.right))
        t = s.truth
        axis = t.platform_R @ (t.tip_offset_mm / np.linalg.norm(t.tip_offset_mm))
        truths.append((t.tip_mm, axis, t.beam_hit_mm))
    truth = world.truth()  # the true cameras stand in for a calibration
    return frames, truth.M_left, truth.M_right, truths


def _errors_px(out, truth, M_l, M_r) -> tuple[list[float], list[float]]:
    """Beam and tip errors (px) of one pair's detections against the true projections."""
    tip_mm, axis, hit_mm = truth
    beams = (out.beam_left_px, out.beam_right_px)
    beam_err, tip_err = [], []
    for M, beam, tip in ((M_l, beams[0], out.tip_left), (M_r, beams[1], out.tip_right)):
        if beam is not None and hit_mm is not None:
            beam_err.append(float(np.hypot(*(np.asarray(beam) - project(M, hit_mm[None])[0]))))
        if tip is not None and tip.valid:
            aspect = end_aspect_for_axis(axis, camera_centre_mm(M), tip_mm)
            tip_err.append(float(np.hypot(*(tip_px_with_aspect(tip, aspect) - project(M, tip_mm[None])[0]))))
    return beam_err, tip_err


def _synthetic_frames(n: int, seed: int):
    from orchestrator.bench.synthetic import render_scene, stereo_rig
    rng = np.random.default_rng(seed)
    M_l, M_r = stereo_rig()
    frames = []
    tip = np.array([430.0, 330.0])
    for i in range(n):
        tip = tip + rng.normal(0, 3, 2)  # a few px per frame, like servoing at 30 Hz
        d = np.array([1.0, 0.8]) / np.hypot(1.0, 0.8)
        pair = [render_scene(2 * i + k, "paper", beam_px=tip - 40 * d + [6 * k, 0], tip_px=tip + [6 * k, 0],
                             tool_toward=d) for k in (0, 1)]
        frames.append(tuple(pair))
    return frames, M_l, M_r


def run(pairs: int = 60, scenario: str = "clamped", seed: int = 1, synthetic: bool = False,
        repeats: int = 3) -> dict:
    if synthetic:
        (frames, M_l, M_r), truths = _synthetic_frames(pairs, seed), None
    else:
        frames, M_l, M_r, truths = _sim_frames(pairs, scenario, seed)
    wall, cpu = [], []
    valid = 0
    beam_err, tip_err = [], []
    for rep in range(repeats):
        # fresh: the first pair searches whole frames
        det = _pipeline(M_l, M_r)
        for i, (left, right) in enumerate(frames):
            t0, c0 = time.perf_counter(), time.process_time()
            out = det.process(left, right)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            valid += out.beam_valid and out.tip_valid
            if rep == 0 and truths is not None:   # the repeats give the same detections
                b, t = _errors_px(out, truths[i], M_l, M_r)
                beam_err += b
                tip_err += t
    accuracy = {} if truths is None else {
        "beam_error_px": float(np.mean(beam_err)), "beam_found": len(beam_err),
        "tip_error_px": float(np.mean(tip_err)), "tip_found": len(tip_err), "images": 2 * len(frames)}
    return {"pairs": len(wall), "valid_pairs": valid, **accuracy,
            "wall_median_ms": 1e3 * float(np.median(wall)), "wall_p90_ms": 1e3 * float(np.percentile(wall, 90)),
            "cpu_median_ms": 1e3 * float(np.median(cpu)), "cpu_p90_ms": 1e3 * float(np.percentile(cpu, 90)),
            "opencv_threads": cv2.getNumThreads()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=60)
    ap.add_argument("--scenario", default="clamped")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--synthetic", action="store_true", help="use the tests' renderer, not hardware_sim")
    ap.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (the vision service uses 1)")
    a = ap.parse_args(argv)
    cv2.setNumThreads(a.threads)
    r = run(a.pairs, a.scenario, a.seed, a.synthetic)
    src = ("synthetic" if a.synthetic else f"hardware_sim {a.scenario} seed {a.seed}")
    print(f"{src}: {r['pairs']} pairs ({r['valid_pairs']} with beam and tip valid), "
          f"OpenCV threads {r['opencv_threads']}")
    print(f"per pair: median {r['wall_median_ms']:.2f} ms wall (p90 {r['wall_p90_ms']:.2f}), "
          f"median {r['cpu_median_ms']:.2f} ms CPU (p90 {r['cpu_p90_ms']:.2f})")
    if "tip_error_px" in r:
        print(f"vs truth: beam {r['beam_error_px']:.3f} px mean ({r['beam_found']}/{r['images']} images), "
              f"tip {r['tip_error_px']:.3f} px mean ({r['tip_found']}/{r['images']} images)")


if __name__ == "__main__":
    main()
