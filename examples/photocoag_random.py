"""A random policy on micron/Photocoag-v0: uniform actions (tip increments and fire flags), the floor any
policy should clear.

    python examples/photocoag_random.py --scenario handheld --seeds 1-10 [--fidelity F] [--rig-seed 1]

Prints one row per episode (return, how it ended, burns, refused fires, device time) and a summary.
State only (no images): a random policy does not look.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import hardware_sim.envs  # noqa: E402,F401  (registers micron/Photocoag-v0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="handheld", choices=("clamped", "handheld", "phantom"))
    p.add_argument("--fidelity", default=None)
    p.add_argument("--seeds", default="1-10")
    p.add_argument("--rig-seed", type=int, default=None, help="one calibrated rig for every episode")
    p.add_argument("--calibration", default="session", choices=("session", "quick"))
    a = p.parse_args(argv)
    env = gym.make("micron/Photocoag-v0", scenario=a.scenario, fidelity=a.fidelity, calibration=a.calibration,
                   rig_seed=a.rig_seed)
    lo, _, hi = a.seeds.partition("-")
    rows = []
    for seed in range(int(lo), int(hi or lo) + 1):
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        cpu0 = time.process_time()
        ret, steps = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            ret += r
            steps += 1
            if term or trunc:
                break
        errs = info["burn_errors_um"][info["burn_errors_um"] >= 0]
        rows.append((ret, info["end"], len(errs), info["time_s"], info["refused_fires"]))
        print(f"seed {seed:3d}  return {ret:8.2f}  end {info['end']:<14} burns {len(errs):2d} "
              f"(errors {np.round(errs).astype(int).tolist()} um)  refused fires {info['refused_fires']:4d} "
              f"{info['refusals']}  device time {info['time_s']:.3f} s  steps {steps}  "
              f"cpu {time.process_time() - cpu0:.2f} s", flush=True)
    rets = np.array([r[0] for r in rows])
    ends = {e: sum(1 for r in rows if r[1] == e) for e in sorted({r[1] for r in rows})}
    print(f"{len(rows)} episodes: return mean {rets.mean():.2f} (spread {rets.std():.2f}, worst {rets.min():.2f}); "
          f"ends {ends}; burns per episode {np.mean([r[2] for r in rows]):.2f}; "
          f"device time {np.mean([r[3] for r in rows]):.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
