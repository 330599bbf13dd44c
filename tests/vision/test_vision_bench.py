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
