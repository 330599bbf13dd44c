"""How fast micron/Photocoag-v0 steps against real time, on one core, over several rigs.

    python -m hardware_sim.envs.bench [--scenario handheld] [--seeds 1-10] [--seconds 2] [--fidelity F]
                                      [--rig-cache DIR]

Pins itself to one CPU and, for each rig seed, runs one after the other: the bare World (its own
step loop, the reference), the environment state-only at 1 and 10 ticks per step, and with images
at 1 tick per step (the frames at the camera rate, as by default, and with hold_frames=True, a
copy of the latest pair in every step). Each figure is device seconds per CPU second of this
process (CPU time, not wall time, so other load on a shared machine changes it less); the summary
gives the mean, the spread (std) and the worst over the seeds. The rig's calibration at reset is
not counted (it is cached, and timed apart).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

ROWS = (("World.step alone (reference)", None),
        ("env state-only, 1 tick/step", dict(images=False, ticks_per_step=1)),
        ("env state-only, 10 ticks/step", dict(images=False, ticks_per_step=10)),
        ("env images, 1 tick/step", dict(images=True, ticks_per_step=1)),
        ("env images, 1 tick/step, hold_frames", dict(images=True, ticks_per_step=1, hold_frames=True)))


def _cpu(fn) -> float:
    c0 = time.process_time()
    fn()
    return time.process_time() - c0


def seeds_arg(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="handheld")
    p.add_argument("--fidelity", default=None)
    p.add_argument("--seeds", default="1-10", help="rig seeds, e.g. 1-10 or 1,4,7")
    p.add_argument("--seconds", type=float, default=2.0, help="device seconds per row")
    p.add_argument("--calibration", default="quick", choices=("session", "quick"))
    p.add_argument("--rig-cache", default=None, help="calibrated rigs kept here (default $MICRON_RIG_CACHE)")
    a = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import cv2
    cv2.setNumThreads(1)
    import gymnasium as gym

    import hardware_sim.envs  # noqa: F401
    from hardware_sim.envs import rig as rig_mod
    from hardware_sim.envs.photocoag import prepared_rig

    cache = rig_mod.cache_dir(a.rig_cache)
    ticks = int(round(a.seconds * 1000))
    hold = np.zeros(4, np.float32)   # hold the goal, never fire: the episode runs the whole time
    seeds = seeds_arg(a.seeds)
    x = np.full((len(seeds), len(ROWS)), np.nan)
    print(f"{a.scenario}, {a.fidelity or 'ideal'} rig, {a.seconds:g} device s per row; x real time = device s / CPU s")
    print(f"{'seed':>4s} {'calib cpu s':>11s} " + " ".join(f"{i + 1:>6d}" for i in range(len(ROWS))), flush=True)
    for si, seed in enumerate(seeds):
        calib = _cpu(lambda: prepared_rig(a.scenario, seed, a.fidelity, a.calibration, None, cache))
        for ri, (_, kw) in enumerate(ROWS):
            if kw is None:
                w = prepared_rig(a.scenario, seed, a.fidelity, a.calibration, None, cache).world
                cpu = _cpu(lambda: w.run(ticks))
            else:
                env = gym.make("micron/Photocoag-v0", scenario=a.scenario, fidelity=a.fidelity,
                               calibration=a.calibration, rig_seed=seed, random_start_s=0.0,
                               time_limit_s=a.seconds + 1.0, rig_cache=cache, **kw)
                env.reset(seed=0)
                n = ticks // kw["ticks_per_step"]
                cpu = _cpu(lambda: [env.step(hold) for _ in range(n)])
                env.close()
            x[si, ri] = a.seconds / cpu
        print(f"{seed:4d} {calib:11.1f} " + " ".join(f"{v:6.1f}" for v in x[si]), flush=True)
    print("\nx real time (CPU), over seeds " + a.seeds)
    print(f"{'':40s} {'mean':>6s} {'spread':>6s} {'worst':>6s}")
    for ri, (label, _) in enumerate(ROWS):
        col = x[:, ri]
        print(f"{ri + 1}. {label:37s} {col.mean():6.2f} {col.std():6.2f} {col.min():6.2f}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end (a shared machine)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
