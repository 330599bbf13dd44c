import copy
import json

import cv2
import numpy as np
import pytest

from orchestrator.errors import ResultError
from orchestrator.patterns import paper_pattern, place_on_plane
from orchestrator.paper import PAPER_BY_SETTING, PAPER_TABLE1, setting_of
from orchestrator.report import build_result, load_result, validate_result, write_result
from orchestrator.table1 import fig8_png, format_row, table1
from services.scoring.image import score_image, score_truth
from tests.scoring.scoring_synth import MAPPING, render

UV = paper_pattern().targets_uv_mm
PLANE = dict(plane_point_mm=[0.1, -0.2, 0.05], plane_normal=[0.02, -0.01, 1.0], axis_u=[1.0, 0.0, 0.0])


def _trial(scenario="clamped", threshold_um=50.0, rate_hz=None, error_mm=0.03, time_s=24.0, seed=0,
           image_score=None, **kw):
    rng = np.random.default_rng(seed)
    burns_uv = UV + rng.normal(0, error_mm, UV.shape)
    burns_uv[3] = np.nan  # one target not burnt
    errors = score_truth(UV, [None if np.isnan(b).any() else b for b in burns_uv]).errors_um
    return build_result(
        scenario=scenario,
        seed=seed,
        threshold_um=threshold_um,
        rate_hz=rate_hz,
        targets_mm=place_on_plane(UV, **PLANE),
        targets_uv_mm=UV,
        burns_mm=place_on_plane(np.nan_to_num(burns_uv), **PLANE) + np.where(np.isnan(burns_uv[:, :1]), np.nan, 0),
        burns_uv_mm=burns_uv,
        errors_um=errors,
        image_errors_um=None if image_score is None else image_score.errors_um,
        time_s=time_s,
        refusals={"beam_not_seen": 4, "error_above_threshold": 17},
        versions={"hardware_sim": "0.1.0"},
        **kw,
    )


def test_paper_table1_is_the_published_one():
    assert len(PAPER_TABLE1) == 8
    r = PAPER_BY_SETTING
    assert (r["clamped_20um"].mean_um, r["clamped_20um"].std_um, r["clamped_20um"].max_um, r["clamped_20um"].time_s) == (26, 11, 69, 31.9)
    assert (r["handheld_manual_0.5hz"].std_um, r["handheld_manual_1.0hz"].max_um) == (57, 265)
    assert (r["handheld_auto_100um"].mean_um, r["handheld_auto_100um"].time_s) == (38, 22.9)
    assert (r["phantom_auto_100um"].mean_um, r["phantom_auto_100um"].max_um) == (65, 175)


def test_build_validate_write_load_round_trip(tmp_path):
    img = render(np.delete(UV, 3, axis=0), "paper", seed=1)
    image = score_image(img, UV, MAPPING)
    res = _trial(image_score=image, extra={"calibration": {"reprojection_px": 3.2}})
    s = res["summary"]
    assert (s["planned"], s["burnt"]) == (32, 31) and s["time_s"] == 24.0
    assert 15 < s["mean_um"] < 60 and s["max_um"] >= s["mean_um"]
    assert res["image_summary"]["burnt"] == 31 and res["setting"] == "clamped_50um"
    t3 = res["targets"][3]
    assert t3["burn_mm"] is None and t3["error_um"] is None and t3["image_error_um"] is None
    t0 = res["targets"][0]
    assert len(t0["target_mm"]) == 3 and len(t0["burn_uv_mm"]) == 2 and t0["error_um"] > 0
    assert res["refusals"] == {"beam_not_seen": 4, "error_above_threshold": 17}
    assert {"python", "numpy", "opencv", "scipy", "orchestrator", "hardware_sim"} <= set(res["versions"])
    assert res["calibration"] == {"reprojection_px": 3.2}
    path = write_result(tmp_path / "run" / "result.json", res)
    assert load_result(path) == json.loads(json.dumps(res))


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda r: r.pop("refusals"), "refusals"),
        (lambda r: r["summary"].pop("time_s"), "summary.time_s"),
        (lambda r: r["summary"].__setitem__("burnt", 30), "summary.burnt"),
        (lambda r: r["summary"].__setitem__("mean_um", float("nan")), "summary.mean_um"),
        (lambda r: r["targets"][2].__setitem__("target_mm", [0, 0]), "targets[2].target_mm"),
        (lambda r: r["targets"][4].__setitem__("error_um", None), "targets[4]"),
        (lambda r: r["targets"][5].__setitem__("id", 0), "targets[5].id"),
        (lambda r: r["targets"].pop(), "targets has 31"),
        (lambda r: r.__setitem__("seed", "7"), "seed"),
        (lambda r: r.update(threshold_um=None, rate_hz=None), "threshold_um"),
        (lambda r: r["refusals"].__setitem__("x", -1), "refusals"),
        (lambda r: r["versions"].__setitem__("numpy", 2), "versions"),
    ],
)
def test_validator_names_the_broken_field(mutate, field):
    res = _trial()
    validate_result(res)
    bad = copy.deepcopy(res)
    mutate(bad)
    with pytest.raises(ResultError) as err:
        validate_result(bad)
    assert field in str(err.value)


def test_setting_of():
    assert setting_of({"scenario": "clamped", "threshold_um": 20.0, "rate_hz": None}) == "clamped_20um"
    assert setting_of({"scenario": "handheld", "threshold_um": 100, "rate_hz": None}) == "handheld_auto_100um"
    assert setting_of({"scenario": "handheld_manual", "threshold_um": None, "rate_hz": 1}) == "handheld_manual_1.0hz"
    assert setting_of({"scenario": "handheld", "threshold_um": None, "rate_hz": 0.5}) == "handheld_manual_0.5hz"
    assert setting_of({"scenario": "eye_phantom", "threshold_um": 100.0, "rate_hz": None}) == "phantom_auto_100um"
    assert setting_of({"scenario": "clamped", "threshold_um": 30.0, "rate_hz": None}) == "clamped_30um"
    assert setting_of({"setting": "custom", "scenario": "x"}) == "custom"


def test_format_row_puts_ours_beside_the_paper():
    res = _trial(error_mm=0.02)
    line = format_row(res)
    s = res["summary"]
    assert line.startswith("clamped     50 um  seed 0    burnt 31/32  ")
    assert f"mean {s['mean_um']:6.1f} um  std {s['std_um']:6.1f} um  max {s['max_um']:6.1f} um  time   24.0 s" in line
    assert line.endswith("(paper: 26 / 13 / 73 um, 24.2 s)")
    assert "paper" not in format_row({**res, "threshold_um": 30.0})      # no such setting in Table I
    # the simulated rig's fidelity, when the result records one (older results do not)
    assert format_row({**res, "fidelity": "realistic"}).startswith("clamped     50 um  realistic rig  seed 0    burnt")


def test_table1_aggregates_trials_and_draws_fig8(tmp_path):
    clamped = [_trial(seed=k, time_s=t) for k, t in enumerate((23.0, 24.0, 26.0))]
    manual = [_trial(scenario="handheld_manual", threshold_um=None, rate_hz=1.0, error_mm=0.08, time_s=32.5, seed=7)]
    odd = [_trial(threshold_um=30.0, seed=9)]
    md, tab = table1(clamped + manual + odd)

    rows = {r["setting"]: r for r in tab["rows"]}
    assert list(rows)[:8] == [p.setting for p in PAPER_TABLE1] and "clamped_30um" in rows
    c = rows["clamped_50um"]
    means = [r["summary"]["mean_um"] for r in clamped]
    assert c["trials"] == 3 and (c["burnt"], c["planned"]) == (93, 96)
    assert c["ours"]["mean_um"]["mean"] == pytest.approx(np.mean(means))
    assert c["ours"]["mean_um"]["spread"] == pytest.approx(np.std(means, ddof=1))
    assert c["ours"]["max_um"]["mean"] == pytest.approx(np.mean([r["summary"]["max_um"] for r in clamped]))
    assert c["ours"]["time_s"]["mean"] == pytest.approx(np.mean([23.0, 24.0, 26.0]))
    assert c["paper"] == {"mean_um": 26, "std_um": 13, "max_um": 73, "time_s": 24.2}
    assert rows["handheld_manual_1.0hz"]["ours"]["mean_um"]["spread"] == 0.0
    assert rows["clamped_20um"]["ours"] is None and rows["clamped_30um"]["paper"] is None
    assert f"| clamped, 50 µm | 3 | 93/96 | {np.mean(means):.1f} ± {np.std(means, ddof=1):.1f} (26) |" in md
    assert "| clamped, 20 µm | 0 | 0/0 | — (26) | — (11) | — (69) | — (31.9) |" in md
    json.dumps(tab, allow_nan=False)

    md_img, tab_img = table1(clamped, source="image_summary")
    assert all(r["ours"] is None for r in tab_img["rows"])  # these trials had no image analysis
    with pytest.raises(ResultError):
        table1(clamped, source="nope")

    png = fig8_png(tab, tmp_path / "fig8.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    im = cv2.imread(str(png))
    assert im is not None and im.shape[0] > 300 and im.shape[1] > 600


def test_bench_resume_keeps_only_completed_valid_runs(tmp_path):
    from orchestrator.cli.bench import _completed
    res = _trial()
    run = tmp_path / "clamped-50um-1hz-s1"
    run.mkdir()
    assert _completed(run) is None                                   # nothing there
    write_result(run / "result.json", res)
    (run / "session.json").write_text(json.dumps({"status": "aborted"}))
    assert _completed(run) is None                                   # an aborted run is redone
    (run / "session.json").write_text(json.dumps({"status": "done"}))
    assert _completed(run)["summary"] == json.loads(json.dumps(res))["summary"]
    bad = copy.deepcopy(res)
    bad["summary"].pop("time_s")
    (run / "result.json").write_text(json.dumps(bad))
    assert _completed(run) is None                                   # a broken result is redone
    (run / "result.json").write_text("")
    assert _completed(run) is None


def test_table1_puts_the_papers_algorithm_beside_ours_per_setting():
    ours = [_trial(seed=k, error_mm=0.01, time_s=3.0) for k in (1, 2)]
    paper = [{**_trial(seed=k, error_mm=0.03, time_s=20.0), "algorithm": "paper"} for k in (1, 2)]
    md, tab = table1([{**r, "algorithm": "micron"} for r in ours] + paper)
    rows = [(r["setting"], r["algorithm"]) for r in tab["rows"]]
    assert rows[:4] == [("clamped_20um", "micron"), ("clamped_20um", "paper"),
                        ("clamped_50um", "micron"), ("clamped_50um", "paper")]
    c = {r["algorithm"]: r for r in tab["rows"] if r["setting"] == "clamped_50um"}
    assert c["micron"]["trials"] == c["paper"]["trials"] == 2
    assert c["paper"]["ours"]["time_s"]["mean"] == pytest.approx(20.0)
    assert c["micron"]["ours"]["time_s"]["mean"] == pytest.approx(3.0)
    assert "| clamped, 50 µm · paper | 2 |" in md and "| clamped, 50 µm · micron | 2 |" in md
    # the row a session prints names its algorithm (older results name none)
    assert "realistic rig  paper algorithm  seed 1 " in format_row({**paper[0], "fidelity": "realistic"})
    # results without an algorithm are micron's: one row per setting, labelled as before
    _, alone = table1(ours)
    assert [r["algorithm"] for r in alone["rows"]][:2] == ["micron", "micron"]
    assert alone["rows"][1]["label"] == "clamped, 50 µm"


def test_bench_table1_on_workers_writes_the_table(tmp_path, monkeypatch):
    # `micron bench table1 --workers N`: the sessions are a sweep's tasks (stood in for here); the table
    # is written from their records (this path once ran 24 sessions and then failed on a NameError)
    from orchestrator.bench import sweep
    from orchestrator.cli.app import build_parser
    seen = []

    def execute(tasks, workers, scheduler, resume):
        seen.extend(tasks)
        return {t.run_id: ({"status": "failed", "why": "timeout"} if t.scenario == "manual" and t.seed == 2 else
                           {"status": "done", "result": {**_trial(scenario=t.scenario, threshold_um=t.threshold_um,
                                                                  rate_hz=t.rate_hz, seed=t.seed),
                                                           "photo_summary": {"planned": 32, "burnt": 31, "mean_um": 20.0 + t.seed,
                                                                             "std_um": 5.0, "max_um": 40.0}}})
                for t in tasks}
    monkeypatch.setattr(sweep, "execute", execute)
    args = build_parser().parse_args(["bench", "table1", "--algorithm", "micron", "--trials", "2", "--workers", "2",
                                      "--only", "clamped_50um", "handheld_manual_1.0hz", "--out", str(tmp_path)])
    assert args.func(args) == 1                       # one run failed: the table says so
    assert sorted((t.scenario, t.seed) for t in seen) == [("clamped", 1), ("clamped", 2), ("manual", 1), ("manual", 2)]
    tab = json.loads((tmp_path / "table1.json").read_text())
    rows = {r["setting"]: r for r in tab["rows"]}
    assert rows["clamped_50um"]["trials"] == 2 and rows["handheld_manual_1.0hz"]["trials"] == 1
    assert tab["failed"] == [{"scenario": "manual", "threshold_um": 100.0, "rate_hz": 1.0, "seed": 2, "why": "timeout"}]
    assert "Failed runs:" in (tmp_path / "table1.md").read_text() and (tmp_path / "fig8.png").is_file()
    # the photograph's errors (as the paper's lab scored) beside the truth's, with the treatment's time
    photo = {r["setting"]: r for r in tab["photograph"]["rows"]}["clamped_50um"]["ours"]
    assert photo["mean_um"]["mean"] == pytest.approx(21.5) and photo["time_s"]["mean"] == pytest.approx(24.0)
    assert "| clamped, 50 µm | 2 | 62/64 | 21.5 ± 0.7 (26) | 5.0 ± 0.0 (13) | 40.0 ± 0.0 (73) | 24.0 ± 0.0 (24.2) |" \
        in (tmp_path / "table1.md").read_text().split("post-operative photograph")[1]
