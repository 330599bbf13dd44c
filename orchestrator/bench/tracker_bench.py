"""Per-frame processing time of the tracker core on rendered phantom frames.

    python -m orchestrator.bench.tracker_bench [--frames 200] [--seed 1] [--threads 1]

The frames are rendered first (the simulator's time is not counted), with the probe held by the hand,
the laser firing now and then (flashes and burns) and a plan after one second, so every stage runs:
detection, localisation, map fusion and the 3D lift. Each frame is timed as the node times it (wall
clock around `Tracker.process`); the process CPU time is printed too, since on a shared machine the
wall clock also counts other processes' turns. Goal: median <= 10 ms.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import cv2
import numpy as np


def render(seed: int, frames: int, fire_every_s: float = 0.7):
    from hardware_sim.world import World
    w = World.from_scenario("phantom", seed=seed)
    w.set_laser_armed(True)
    out, next_fire = [], fire_every_s
    while len(out) < frames:
        o = w.step()
        if w.t_s >= next_fire:
            w.request_fire()
            next_fire += fire_every_s
        if o.frame_due:
            out.append((o.stamp_ns, o.frame_index, w.render_pair()[0]))
    tr = w.truth()
    return out, tr.M_left, tr.M_right


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m orchestrator.bench.tracker_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (the node uses 1)")
    a = ap.parse_args(argv)
    cv2.setNumThreads(a.threads)
    from services.tracker.tracker import Tracker
    from services.geometry.plane import plane_from_normal_point, plane_homography

    print(f"rendering {a.frames} phantom frames (seed {a.seed}) ...", flush=True)
    frames, M_l, M_r = render(a.seed, a.frames)
    tracker = Tracker()
    tracker.set_calibration(M_l, M_r)
    plane = plane_from_normal_point(np.array([0.0, 0.0, 1.0]), np.zeros(3))  # the phantom's bottom, roughly
    tracker.add_surface(1, plane_homography(M_l, M_r, plane))
    wall, cpu = [], []
    for i, (stamp, seq, img) in enumerate(frames):
        if i == 30:
            tracker.set_reference(stamp - 1, 1)
        c0, t0 = time.process_time_ns(), time.perf_counter_ns()
        tracker.process(img, stamp, seq)
        wall.append((time.perf_counter_ns() - t0) / 1e6)
        cpu.append((time.process_time_ns() - c0) / 1e6)
    wall, cpu = np.array(wall[1:]), np.array(cpu[1:])  # the first frame only starts the map
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"frames {len(wall)}  opencv threads {a.threads}  cores {os.cpu_count()}  load avg {load:.1f}")
    print(f"wall ms: median {np.median(wall):.2f}  p90 {np.percentile(wall, 90):.2f}  max {wall.max():.2f}")
    print(f"cpu  ms: median {np.median(cpu):.2f}  p90 {np.percentile(cpu, 90):.2f}  max {cpu.max():.2f}")
    print(f"median processing time per frame: {np.median(wall):.2f} ms (goal <= 10 ms): "
          f"{'ok' if np.median(wall) <= 10.0 else 'OVER'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
