"""How fast micron/Photocoag-v0 steps against real time, on one core.

    python -m hardware_sim.envs.bench [--scenario handheld] [--seconds 5] [--fidelity F]

Pins itself to one CPU and runs, in one process and one after the other: the bare World (its own
step loop, the reference), the environment state-only at 1 and 10 ticks per step, and with images
at 1 tick per step. Each row is device seconds per CPU second of this process (CPU time, not wall
time, so other load on a shared machine changes it less) and per wall second. The rig's
calibration at reset is not counted (it is cached per process and timed apart).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _timed(fn) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - w0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="handheld")
    p.add_argument("--fidelity", default=None)
    p.add_argument("--seconds", type=float, default=5.0, help="device seconds per row")
    p.add_argument("--calibration", default="quick", choices=("session", "quick"))
    a = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import cv2
    cv2.setNumThreads(1)
    import gymnasium as gym

    import hardware_sim.envs  # noqa: F401
    from hardware_sim.envs.photocoag import prepared_rig

    cpu, wall = _timed(lambda: prepared_rig(a.scenario, 1, a.fidelity, a.calibration, None))
    print(f"rig calibration ({a.calibration}, {a.scenario}, seed 1): cpu {cpu:.1f} s, wall {wall:.1f} s (once per rig)")
    ticks = int(round(a.seconds * 1000))

    def bare():
        w = prepared_rig(a.scenario, 1, a.fidelity, a.calibration, None).world
        return lambda: w.run(ticks)

    rows = [("World.step alone (reference)", bare())]
    for label, kw in (("env state-only, 1 tick/step", dict(images=False, ticks_per_step=1)),
                      ("env state-only, 10 ticks/step", dict(images=False, ticks_per_step=10)),
                      ("env images, 1 tick/step", dict(images=True, ticks_per_step=1))):
        env = gym.make("micron/Photocoag-v0", scenario=a.scenario, fidelity=a.fidelity, calibration=a.calibration,
                       rig_seed=1, random_start_s=0.0, time_limit_s=a.seconds + 1.0, **kw)
        env.reset(seed=0)
        hold = np.zeros(4, np.float32)   # hold the goal, never fire: the episode runs the whole time
        n = ticks // kw["ticks_per_step"]
        rows.append((label, lambda env=env, n=n: [env.step(hold) for _ in range(n)]))
    print(f"{'':34s} {'device s':>8s} {'cpu s':>7s} {'wall s':>7s} {'x real time (cpu)':>18s} {'(wall)':>7s}")
    for label, fn in rows:
        cpu, wall = _timed(fn)
        print(f"{label:34s} {a.seconds:8.2f} {cpu:7.2f} {wall:7.2f} {a.seconds / cpu:18.1f} {a.seconds / wall:7.1f}",
              flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine: wall figures vary)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
