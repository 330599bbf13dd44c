"""The vision bench runs the service's pipeline on simulator frames and scores it against truth
(its timing is printed, not asserted: numbers are reached in benchmarks, not in timed tests)."""
from orchestrator.bench import vision_bench as bench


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
