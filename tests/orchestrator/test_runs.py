"""`micron runs` over run folders made here: list, show, clean --keep / --older-than, and the errors."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import orchestrator.cli.app as cli
from orchestrator.cli import preflight
from orchestrator.cli import runs as runs_cli


def make_run(root: Path, name: str, mcap_bytes: int = 1000, status: str = "done", age_s: float = 0.0) -> Path:
    d = root / name
    (d / "logs").mkdir(parents=True)
    (d / "session.mcap").write_bytes(b"\0" * mcap_bytes)
    (d / "postop.png").write_bytes(b"png")
    (d / "session.json").write_text(json.dumps({"status": status}))
    (d / "result.json").write_text(json.dumps({
        "scenario": "handheld", "seed": 4, "threshold_um": 100.0, "rate_hz": 1.0, "status": status,
        "summary": {"planned": 32, "burnt": 32, "mean_um": 11.2, "std_um": 5.3, "max_um": 22.4, "time_s": 2.2},
        "postop_png": str(d / "postop.png")}))
    if age_s:
        t = time.time() - age_s
        os.utime(d, (t, t))
    return d


def test_list_show_and_clean_keep(tmp_path, capsys):
    root = tmp_path / "runs"
    for i, size in enumerate((3_000_000, 2_000_000, 1_000_000)):
        make_run(root, f"2026010{i + 1}-120000-handheld-s4", size)
    assert cli.main(["runs", "--dir", str(root)]) == 0
    out = capsys.readouterr().out
    assert out.index("20260101") < out.index("20260103")            # oldest first
    row = next(line for line in out.splitlines() if "20260101-120000" in line)
    assert "2026-01-01 12:00:00" in row and "handheld" in row and "3.0 MB" in row and "burnt 32/32" in row
    assert "runs: 3 in" in out and "6.0 MB" in out

    assert cli.main(["runs", "--dir", str(root), "show", "0102"]) == 0
    out = capsys.readouterr().out
    assert "burnt 32/32" in out and "(paper:" in out and "postop.png" in out
    assert f"micron runs replay {root / '20260102-120000-handheld-s4'}" in out and "micron export --foxglove" in out

    assert cli.main(["runs", "--dir", str(root), "clean", "--keep", "1"]) == 0
    out = capsys.readouterr().out
    assert [p.name for p in root.iterdir()] == ["20260103-120000-handheld-s4"]
    assert "removed 2 of 3 runs, freed 5.0 MB; 1 left" in out


def test_clean_older_than_and_refusals(tmp_path, capsys):
    root = tmp_path / "runs"
    make_run(root, "old-one", age_s=10 * 86400)
    make_run(root, "new-one")
    assert cli.main(["runs", "--dir", str(root), "clean"]) == 2           # says what it needs, removes nothing
    assert "--keep N" in capsys.readouterr().err and len(list(root.iterdir())) == 2
    assert cli.main(["runs", "--dir", str(root), "clean", "--older-than", "7d", "--dry-run"]) == 0
    assert "would remove 1 of 2" in capsys.readouterr().out and len(list(root.iterdir())) == 2
    assert cli.main(["runs", "--dir", str(root), "clean", "--older-than", "7d"]) == 0
    assert [p.name for p in root.iterdir()] == ["new-one"]
    assert cli.main(["runs", "--dir", str(root), "show", "nothing-like-it"]) == 2
    assert "no run 'nothing-like-it'" in capsys.readouterr().err


def test_after_session_warns_over_the_limit(tmp_path, capsys, monkeypatch):
    root = tmp_path / "runs"
    run = make_run(root, "20260101-120000-handheld-s4", 2_000_000)
    monkeypatch.setenv("MICRON_RUNS_WARN_GB", "0.001")
    runs_cli.after_session(run, json.loads((run / "result.json").read_text()))
    cap = capsys.readouterr()
    assert f"run folder:  {run}" in cap.out and "postop.png" in cap.out and "micron runs replay" in cap.out
    assert "warning:" in cap.err and "micron runs clean --keep 5" in cap.err
    monkeypatch.setenv("MICRON_RUNS_WARN_GB", "1")
    runs_cli.after_session(run, None)
    assert "warning" not in capsys.readouterr().err


def test_set_up_errors_are_one_line_with_the_fix(capsys, monkeypatch):
    port = __import__("orchestrator.cli.launcher", fromlist=["free_port"]).free_port()
    monkeypatch.setenv("MICRON_ZENOH_CONNECT", f"tcp/127.0.0.1:{port}")
    assert cli.main(["status", "--endpoint", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith(f"micron status: cannot reach a Zenoh router at tcp/127.0.0.1:{port}") and "micron up" in err
    assert preflight.explain(ValueError("a bug")) is None                 # a bug keeps its traceback
