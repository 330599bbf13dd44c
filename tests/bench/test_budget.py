"""`micron bench budget`: every variant on the same seeds, each run's figures from truth and from the
photograph at the burns' true centres, the spread and the worst over the seeds, failures reported (the
sessions are stood in for here; a real one is tests/orchestrator's)."""
from __future__ import annotations

import json

import pytest

from orchestrator.cli import bench
from orchestrator.cli.app import build_parser


def _result(seed: int, off: tuple, truth_um: list[float], photo_um: list[float]) -> dict:
    return {"summary": {"planned": len(truth_um), "burnt": len(truth_um), "mean_um": sum(truth_um) / len(truth_um),
                        "max_um": max(truth_um), "time_s": 4.0 + seed},
            "targets": [{"id": k, "error_um": e} for k, e in enumerate(truth_um)],
            "photo_summary": {"true_centres": {"mean_um": sum(photo_um) / len(photo_um), "max_um": max(photo_um),
                                               "errors_um": photo_um}}}


def _fake_session(calls):
    def run_session(run):
        calls.append((run.fidelity, tuple(run.without), run.seed, run.algorithm))
        if run.without == ["stewart"] and run.seed == 2:
            return 1, {"aborted": "treatment not finished"}
        worse = 0.0 if run.fidelity == "ideal" else (10.0 if not run.without else 5.0)
        return 0, _result(run.seed, tuple(run.without), [50.0 + worse, 150.0 + worse], [20.0 + worse, 120.0 - worse])
    return run_session


def test_budget_runs_every_variant_on_the_same_seeds_and_scores_both_measures(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(bench, "run_session", _fake_session(calls))
    args = build_parser().parse_args(["bench", "budget", "--scenario", "handheld", "--threshold-um", "100",
                                      "--effects", "bent_fibre", "stewart", "--trials", "2", "--out", str(tmp_path)])
    assert args.func(args) == 1                       # one run failed: the budget says so
    assert sorted({c[:2] for c in calls}) == [("ideal", ()), ("realistic", ()), ("realistic", ("bent_fibre",)),
                                               ("realistic", ("stewart",))]
    assert {c[2] for c in calls} == {1, 2} and {c[3] for c in calls} == {"micron"}
    rows = {r["variant"]: r for r in json.loads((tmp_path / "budget.json").read_text())["rows"]}
    real = rows["realistic"]
    assert real["runs"] == 2 and real["burnt"] == 4
    assert real["truth_mean_um"]["mean"] == pytest.approx(110.0) and real["truth_worst_burn_um"] == 160.0
    assert real["truth"] == {"within": 2, "scored": 4}          # 60 in, 160 out, on both seeds
    assert real["photo"] == {"within": 2, "scored": 4}          # 30 in, 110 out
    assert real["time_s"]["worst"] == 6.0 and real["time_s"]["mean"] == pytest.approx(5.5)
    assert rows["ideal"]["photo"] == {"within": 2, "scored": 4} and rows["ideal"]["photo_worst_burn_um"] == 120.0
    assert rows["without stewart"]["runs"] == 1
    text = (tmp_path / "budget.md").read_text()
    assert "without stewart seed 2: treatment not finished" in text
    assert "| realistic | 2/2 | 4/4 | 70.0 (0.0, 70.0) | 110.0 | 2/4 (50.0 %) | 110.0 (0.0, 110.0) |" in text


def test_budget_on_workers_gives_each_variant_its_own_runs(tmp_path, monkeypatch):
    from orchestrator.bench import sweep
    seen = []

    def execute(tasks, workers, scheduler, resume):
        seen.extend(tasks)
        out = {}
        for t in tasks:
            without = t.args[t.args.index("--without") + 1:t.args.index("--algorithm")] if "--without" in t.args else []
            out[t.run_id] = {"status": "done", "result": _result(t.seed, tuple(without), [40.0, 90.0], [10.0, 30.0])}
        return out
    monkeypatch.setattr(sweep, "execute", execute)
    args = build_parser().parse_args(["bench", "budget", "--effects", "laser", "--trials", "3", "--workers", "2",
                                      "--algorithm", "paper", "--out", str(tmp_path)])
    assert args.func(args) == 0
    assert len(seen) == 9 and len({t.run_id for t in seen}) == 9 and len({t.out for t in seen}) == 9
    assert {tuple(t.args) for t in seen if t.seed == 1} == {("--fidelity", "realistic", "--algorithm", "paper"),
                                                            ("--fidelity", "ideal", "--algorithm", "paper"),
                                                            ("--fidelity", "realistic", "--without", "laser", "--algorithm", "paper")}
    rows = json.loads((tmp_path / "budget.json").read_text())["rows"]
    assert [r["runs"] for r in rows] == [3, 3, 3] and all(r["truth"] == {"within": 6, "scored": 6} for r in rows)
