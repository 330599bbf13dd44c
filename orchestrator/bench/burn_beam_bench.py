"""The beam spot beside the burn it has just made, on the realistic rig: how far the beam finder is
from the truth, and how far 1 DN of fresh sensor noise moves it.

    python -m orchestrator.bench.burn_beam_bench [--seeds 10] [--gaps-mm 0.14 0.16 0.18 0.20]

Every move off a target starts with the spot partly on the fresh burn, which reflects little of the
beam and is left out of the spot's centre. Per seed: a clamped realistic World fires one pulse, then
the beam settles at each gap from the burn (a seeded direction) and each camera's frame is searched
on its own and with fresh noise added. The truth is the beam's hit projected through the true camera
and the rig's lens distortion; the beam is at rest, so no latency or blur enters it.
docs/fidelity.md ("The beam beside a fresh burn") has what it measured: a change that did not land, and
the one that did (b4a4739).
"""
from __future__ import annotations

import argparse

import numpy as np

from hardware_sim.world import World
from orchestrator.bench.simdata import NOMINAL_OFFSET_MM, settle
from services.vision.beam import detect_beam


def beside_a_burn(seed: int, gap_mm: float, angle_rad: float, standoff_mm: float = 3.0):
    """The two cameras' frames of the beam at rest gap_mm from the burn it has just made, and its true
    pixel in each (distortion included)."""
    w = World.from_scenario("clamped", seed=seed, fidelity="realistic")
    w.set_enabled(True)
    A, d0 = w.aim_point_mm, w.neutral_beam_dir
    rcm = float(np.linalg.norm(w.neutral_tip_mm - w.rcm_mm))

    def go(x: float, y: float) -> None:
        tip = A + np.array([x, y, 0.0]) - standoff_mm * d0
        w.set_goal(tip, tip - rcm * d0, NOMINAL_OFFSET_MM)
        settle(w, 400)
    go(0.0, 0.0)
    w.set_laser_armed(True)
    w.request_fire()
    w.run(60)                      # the 20 ms pulse and the burn's smear
    w.set_laser_armed(False)
    go(gap_mm * np.cos(angle_rad), gap_mm * np.sin(angle_rad))
    hit = w.truth().beam_hit_mm
    return w.render_pair(), [w.image_px(ci, hit)[0] for ci in (0, 1)]


def run(seeds: int = 10, gaps_mm=(0.14, 0.16, 0.18, 0.20), noise_dn: float = 1.0, draws: int = 4) -> dict:
    err, moved, lost = [], [], 0
    for seed in range(1, seeds + 1):
        rng = np.random.default_rng(seed)
        for gap in gaps_mm:
            frames, truth = beside_a_burn(seed, gap, rng.uniform(0, 2 * np.pi))
            for img, uv in zip(frames, truth):
                b = detect_beam(img)
                if not b.valid:
                    lost += 1
                    continue
                err.append(float(np.hypot(*(b.uv_px - uv))))
                m = 0.0
                for _ in range(draws):
                    c = detect_beam(np.clip(img + rng.normal(0, noise_dn, img.shape), 0, 255).astype(np.uint8))
                    m = max(m, float(np.hypot(*(c.uv_px - b.uv_px))) if c.valid else np.inf)
                moved.append(m)
    e, mv = np.array(err), np.array(moved)
    return {"images": len(e) + lost, "not_valid": lost, "draws": draws,
            "error_px": {"mean": float(e.mean()), "p50": float(np.median(e)), "p90": float(np.percentile(e, 90)),
                         "max": float(e.max())},
            "moved_px": {"p50": float(np.median(mv)), "max": float(mv.max()), "beyond_0.1": int((mv > 0.1).sum())}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--gaps-mm", type=float, nargs="+", default=[0.14, 0.16, 0.18, 0.20])
    ap.add_argument("--noise-dn", type=float, default=1.0)
    a = ap.parse_args(argv)
    r = run(a.seeds, tuple(a.gaps_mm), a.noise_dn)
    e, m = r["error_px"], r["moved_px"]
    print(f"{r['images']} images, {r['not_valid']} without a valid beam")
    print(f"from the truth, px: mean {e['mean']:.2f}  p50 {e['p50']:.2f}  p90 {e['p90']:.2f}  max {e['max']:.2f}")
    print(f"moved by fresh noise, px (worst of {r['draws']} draws an image): p50 {m['p50']:.3f}  max {m['max']:.3f}  "
          f"beyond 0.1: {m['beyond_0.1']}")


if __name__ == "__main__":
    main()
