"""The vision bench runs the service's pipeline on simulator frames and scores it against truth
(its timing is printed, not asserted: numbers are reached in benchmarks, not in timed tests)."""
import numpy as np

from orchestrator.bench import vision_bench as bench
from services.vision.beam import detect_beam


def test_bench_scores_the_pipeline_against_truth():
    r = bench.run(pairs=6, repeats=1)
    assert r["pairs"] == 6 and r["valid_pairs"] == 6
    assert r["images"] == 12 and r["beam_found"] == 12 and r["tip_found"] == 12
    # sub-pixel on clean simulator frames (the calibration's 'tip detector' figure is ~0.14 px)
    assert r["beam_error_px"] < 0.3 and r["tip_error_px"] < 0.4
    assert r["wall_median_ms"] > 0


def test_burn_beam_bench_finds_the_beam_beside_its_burn():
    # its figures are printed by `python -m orchestrator.bench.burn_beam_bench` (docs/fidelity.md)
    from orchestrator.bench import burn_beam_bench
    r = burn_beam_bench.run(seeds=1, gaps_mm=(0.20,), draws=1)
    assert r["images"] == 2 and r["not_valid"] == 0
    # the truth is the true (distorted) projection: a finder a burn's width off would be tens of px out
    assert 0 < r["error_px"]["max"] < 6.0
    assert 0 < r["moved_px"]["max"] < 6.0


def test_beam_half_on_a_fresh_burn_is_steady_and_centred():
    # The closest gap of the bench's seeds 1, 3 and 5: the spot's centre lies on the burn's edge, half
    # the spot on the burn. The finder that replaced the centroid by a free-sigma fit behind gates was
    # 3.8-5.3 px from the truth on these frames, and 1 DN of fresh noise moved it by up to 5 px.
    from orchestrator.bench.burn_beam_bench import beside_a_burn
    for seed in (1, 3, 5):
        frames, truth = beside_a_burn(seed, 0.14, np.random.default_rng(seed).uniform(0, 2 * np.pi))
        rng = np.random.default_rng(seed)
        for img, uv in zip(frames, truth):
            b = detect_beam(img)
            assert b.valid, b
            assert np.hypot(*(b.uv_px - uv)) < 1.8, (seed, b, uv)
            for _ in range(3):
                c = detect_beam(np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8))
                assert c.valid and np.hypot(*(c.uv_px - b.uv_px)) < 0.3, (seed, b, c)
