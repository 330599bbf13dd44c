"""The project's own controller as a policy for micron/Photocoag-v0: the baseline a learned one must beat.

It is the service pipeline without the processes: vision's FramePipeline finds the beam in the
observed images and triangulates it with the rig's calibration, the tracker (when the eye moves)
follows the vessels, and the controller core (services.controller.core) turns poses and vision into
goals and fire decisions, with configs/controller.yaml's settings and its modelled vision latency,
as `micron session` runs them. Needs images=True and ticks_per_step=1 (the controller's 1 kHz).

    python examples/photocoag_controller.py --scenario handheld --seeds 1-10 [--fidelity F] [--off-plan-um U]
                                            [--config configs/controller.yaml] [--time-limit-s S] [--json OUT]

prints one row per seed (burnt, mean/std/max error against the truth, treatment time, CPU time).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import hardware_sim.envs  # noqa: E402,F401  (registers micron/Photocoag-v0)
from hardware_sim.envs.bench import seeds_arg  # noqa: E402
from services.controller.core import Controller  # noqa: E402
from services.controller.programs import Treat  # noqa: E402
from services.vision.pipeline import FramePipeline  # noqa: E402

CONTROLLER_YAML = Path(__file__).resolve().parents[1] / "configs" / "controller.yaml"
PULSE_NS = 20_000_000   # the laser's pulse the controller holds still for (the device reports it)


class ControllerPolicy:
    def __init__(self, max_increment_mm: float, threshold_um: float = 100.0, config_path: Path = CONTROLLER_YAML,
                 algorithm: str = "micron"):
        cfg = yaml.safe_load(config_path.read_text()) or {}
        self.core_config = cfg.get("controller", {})
        self.algorithms = cfg.get("algorithms", {})
        self.algorithm = algorithm
        self.latency_ns = int(float(cfg.get("node", {}).get("vision_latency_ms", 20.0)) * 1e6)
        self.max_increment_mm = float(max_increment_mm)
        self.threshold_um = float(threshold_um)

    def reset(self, obs: dict, info: dict) -> None:
        if "images" not in obs or obs["asap"].shape[0] != 1:
            raise ValueError("the controller policy needs images=True and ticks_per_step=1")
        rig = info["rig"]
        c = self.ctrl = Controller(self.core_config, self.algorithms)
        c.set_algorithm(self.algorithm)
        c.set_calibration(rig["tip_offset_mm"], rig.get("image_lag_s", 0.0))
        c.set_plane(rig["plane_normal"], rig["plane_point_mm"])
        c.set_phase("treat")
        c.set_operator_enable(True)
        # the plan in ASAP mm from the observed (u, v) frame, as the orchestrator places it
        uv = rig["targets_uv_mm"]
        targets = rig["plan_origin_mm"] + uv[:, :1] * rig["plan_axis_u"] + uv[:, 1:] * rig["plan_axis_v"]
        zones = tuple((z, float(r)) for z, r in zip(rig["zones_mm"], rig["zones_radius_mm"]))
        self.n = len(targets)
        c.start_program(Treat(targets, tuple(range(self.n)), self.threshold_um, rig["d_lim_mm"], rig["rcm_mm"],
                              avoidance_zones=zones, tracking=bool(rig["tracking"])), self._stamp(obs))
        self.vision = FramePipeline()
        self.vision.set_calibration(rig["M_left"], rig["M_right"], rig["tip_offset_mm"])
        self.tracker = None
        if rig["tracking"]:
            from services.tracker.tracker import Tracker
            self.tracker = Tracker()
            self.tracker.set_calibration(rig["M_left"], rig["M_right"])
            self.tracker.add_surface(1, rig["plane_H"])
            self.tracker.set_reference(int(round(rig["plan_stamp_s"] * 1e9)), 1)
        self.results: deque = deque()    # (apply at ns, frame stamp ns, vision result, tracker result)
        self.fired_target: int | None = None
        self.seq = 0
        self._frame(obs)

    @staticmethod
    def _stamp(obs) -> int:
        return int(round(float(obs["time_s"][0]) * 1e9))

    def _frame(self, obs) -> None:
        if not obs["frame_new"]:
            return
        stamp = int(round(float(obs["frame_time_s"][0]) * 1e9))
        left, right = obs["images"][0], obs["images"][1]
        res = self.vision.process(left, right)
        tr = self.tracker.process(left, stamp, self.seq) if self.tracker is not None else None
        self.seq += 1
        self.results.append((stamp + self.latency_ns, stamp, res, tr))

    def act(self, obs: dict) -> np.ndarray:
        c, stamp = self.ctrl, self._stamp(obs)
        if obs["laser_fired"] and self.fired_target is not None:
            c.on_laser_event(stamp, self.fired_target, None, fired=True, pulse_ns=PULSE_NS)
            self.fired_target = None
        elif obs["fire_refused"] and self.fired_target is not None:
            c.on_laser_event(stamp, self.fired_target, None, fired=False, refusals=("device_refused",))
            self.fired_target = None
        self._frame(obs)
        while self.results and self.results[0][0] <= stamp:   # results reach the controller after the latency
            _, fs, res, tr = self.results.popleft()
            c.on_vision(fs, res.beam_valid and res.beam_mm is not None, res.beam_mm, res.beam_reason,
                        res.tip_mm if res.tip_valid else None)
            if tr is not None:
                c.on_tracker(fs, tr.T_3d, tr.healthy)
        row = obs["asap"][-1]
        out = c.on_pose(stamp, row[0:3], Rotation.from_quat(row[3:7]).as_matrix(),
                        row[7:10], Rotation.from_quat(row[10:14]).as_matrix())
        a = np.zeros(4, np.float32)
        if out.goal is not None:
            a[:3] = np.clip((out.goal.tip_mm - obs["goal_mm"]) / self.max_increment_mm, -1.0, 1.0)
        if out.fire is not None:
            a[3] = 1.0
            self.fired_target = out.fire.target_id
        return a


def run_episode(env, policy, seed: int) -> dict:
    cpu0, wall0 = time.process_time(), time.perf_counter()
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    ret, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(policy.act(obs))
        ret += r
        steps += 1
        if term or trunc:
            break
    errs = info["burn_errors_um"][info["burn_errors_um"] >= 0]
    return {"seed": seed, "burnt": int(len(errs)), "planned": int(len(info["burn_errors_um"])),
            "mean_um": float(errs.mean()) if len(errs) else None, "std_um": float(errs.std()) if len(errs) else None,
            "max_um": float(errs.max()) if len(errs) else None, "first_um": float(errs[0]) if len(errs) else None,
            "within_pct": float(100.0 * np.mean(errs <= policy.threshold_um)) if len(errs) else None,
            "treat_time_s": info["treat_time_s"],
            "episode_s": info["time_s"], "return": ret, "steps": steps, "end": info["end"],
            "refusals": info["refusals"], "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}


def summarise(rows: list[dict]) -> str:
    means = np.array([r["mean_um"] for r in rows if r["mean_um"] is not None])
    if not len(means):
        return "no burns"
    worst = np.array([r["max_um"] for r in rows if r["max_um"] is not None])
    within = np.array([r["within_pct"] for r in rows if r["within_pct"] is not None])
    n_in = sum(round(r["within_pct"] * r["burnt"] / 100.0) for r in rows if r["within_pct"] is not None)
    times = np.array([r["treat_time_s"] for r in rows])
    return (f"{len(rows)} seeds: burnt {sum(r['burnt'] for r in rows)}/{sum(r['planned'] for r in rows)}  "
            f"mean of means {means.mean():.2f} um (spread {means.std():.2f}, worst {means.max():.2f})  "
            f"max burn {worst.max():.1f} um  within the threshold {n_in}/{sum(r['burnt'] for r in rows)} burns "
            f"(per seed {within.min():.0f}-{within.max():.0f} %)  "
            f"treat time {times.mean():.2f} s (spread {times.std():.2f}, worst {times.max():.2f})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="handheld", choices=("clamped", "handheld", "phantom"))
    p.add_argument("--fidelity", default=None)
    p.add_argument("--threshold-um", type=float, default=100.0)
    p.add_argument("--seeds", default="1")
    p.add_argument("--calibration", default="session", choices=("session", "quick"))
    p.add_argument("--algorithm", default="micron", choices=("micron", "paper"),
                   help="the pipeline, as `micron session --algorithm` (docs/paper-baseline.md)")
    p.add_argument("--off-plan-um", type=float, default=None,
                   help="end the episode at a burn this far off (default the env's 250; 1e9: burn the whole plan)")
    p.add_argument("--config", type=Path, default=CONTROLLER_YAML, help="the controller's YAML (configs/controller.yaml)")
    p.add_argument("--time-limit-s", type=float, default=None, help="device seconds an episode may last (env: 60)")
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    from hardware_sim.envs.rig import session_config
    calibration = a.calibration if a.algorithm == "micron" else {**session_config(a.calibration), "algorithm": a.algorithm}
    env = gym.make("micron/Photocoag-v0", scenario=a.scenario, fidelity=a.fidelity, images=True,
                   calibration=calibration, **({} if a.off_plan_um is None else {"off_plan_um": a.off_plan_um}),
                   **({} if a.time_limit_s is None else {"time_limit_s": a.time_limit_s}))
    policy = ControllerPolicy(env.unwrapped.max_increment_mm, a.threshold_um, config_path=a.config, algorithm=a.algorithm)
    rows = []
    for s in seeds_arg(a.seeds):
        r = run_episode(env, policy, s)
        rows.append(r)
        print(f"{a.scenario} {a.fidelity or 'default'} {a.algorithm} {a.threshold_um:.0f} um seed {s:3d}  burnt {r['burnt']}/{r['planned']}  "
              f"mean {r['mean_um'] or float('nan'):6.2f} std {r['std_um'] or float('nan'):5.2f} "
              f"max {r['max_um'] or float('nan'):6.2f} um  within {r['within_pct'] if r['within_pct'] is not None else float('nan'):5.1f} %  treat {r['treat_time_s']:.2f} s  end {r['end']}  "
              f"cpu {r['cpu_s']:.1f} s (calibration included when first seen)", flush=True)
    print(summarise(rows))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
