"""`micron bench sweep`: the grid, the table, and the cluster path (a Dask scheduler and two workers
started by Dask's own commands, as on a cluster), with a failed run reported and a resume."""
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator import cli
from orchestrator.bench import sweep
from tests.e2e_helpers import ROOT, short_pattern


def test_grid_expands_and_the_table_has_intervals(tmp_path):
    g = tmp_path / "g.yaml"
    g.write_text("scenarios: [clamped, manual]\nthresholds_um: [50, 100]\nrates_hz: [1.0, 0.5]\n"
                 "seeds: {start: 4, count: 2}\nvariants: {a: {}, b: {MICRON_LOCKSTEP_TICKS: 2}}\n")
    tasks = sweep.load_grid(g, tmp_path)
    # clamped: 2 thresholds x 2 variants x 2 seeds; manual also x 2 rates
    assert len(tasks) == 8 + 16 and len({t.run_id for t in tasks}) == 24
    assert {t.seed for t in tasks} == {4, 5} and tasks[-1].env == {"MICRON_LOCKSTEP_TICKS": "2"}
    recs = [{"cell": tasks[0].cell, "status": "done", "task": {"seed": s},
             "result": {"summary": {"burnt": 4, "planned": 4, "mean_um": m, "std_um": 1.0, "max_um": 9.0,
                                    "time_s": 2.0}}} for s, m in ((4, 10.0), (5, 12.0))]
    md, rows = sweep.table(recs, tasks)
    row = next(r for r in rows if r["cell"] == tasks[0].cell)
    assert row["mean_um"]["mean"] == 11.0 and row["burnt"] == 8
    lo, hi = row["mean_um"]["ci95"]
    assert lo == pytest.approx(11.0 - 12.706 * 1.0, abs=1e-2) and hi == pytest.approx(11.0 + 12.706, abs=1e-2)
    assert "| clamped-50um-a | 2 | 8/8 | 11.0 [-1.7, 23.7]" in md
    bad = tmp_path / "bad.yaml"
    bad.write_text("thresholds_um: [1]\n")
    assert cli.main(["bench", "sweep", str(bad), "--out", str(tmp_path / "o")]) == 2


def _port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_sweep_on_a_dask_cluster_resumes_and_reports_failures(tmp_path):
    dask = str(Path(sys.executable).with_name("dask"))
    port = _port()
    addr = f"tcp://127.0.0.1:{port}"
    # the sweep is under test, not its sessions' recordings: no frames in them (~30 % of a session's CPU)
    env = dict(os.environ, MICRON_RECORD_EXCLUDE="device/camera/**")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        time.sleep(1.0)
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", addr, "--nworkers", "1", "--nthreads", "1",
                                           "--no-dashboard", "--local-directory", str(tmp_path / "dw")],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=ROOT))
        grid = tmp_path / "grid.yaml"
        grid.write_text(f"scenarios: [clamped, nosuch]\nthresholds_um: [100]\nseeds: [3, 4]\n"
                        f"session_config: {ROOT / 'tests' / 'session-short.yaml'}\n"
                        f"pattern: {short_pattern(tmp_path / 'targets.json')}\ntimeout_s: 1500\n")
        out = tmp_path / "sw"
        args = [sys.executable, "-m", "orchestrator.cli", "bench", "sweep", str(grid), "--scheduler", addr,
                "--out", str(out)]
        p = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, env=env, timeout=1800)
        assert p.returncode == 1, p.stdout + p.stderr          # the two `nosuch` runs failed
        s = json.loads((out / "sweep.json").read_text())
        assert s["done"] == 2, p.stdout[-4000:]
        assert sorted(f["run_id"] for f in s["failed"]) == \
            ["nosuch-100um-default-s3", "nosuch-100um-default-s4"]
        assert all("invalid choice" in f["why"] for f in s["failed"])
        runs = [json.loads((out / "runs" / f"clamped-100um-default-s{k}" / sweep.RUN_FILE).read_text())
                for k in (3, 4)]
        assert all(r["result"]["summary"]["burnt"] == 4 for r in runs)
        assert len({r["pid"] for r in runs}) == 2                 # one on each worker
        assert "| clamped-100um-default | 2 | 8/8 |" in p.stdout and "Failed runs:" in p.stdout
        assert (out / "sweep.png").stat().st_size > 1000
        # resumed: the completed runs are kept, only the failed ones run again
        p = subprocess.run(args + ["--resume"], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
        assert "2 kept from before, 2 to run" in p.stdout, p.stdout + p.stderr
        assert json.loads((out / "sweep.json").read_text())["results"] == s["results"]
    finally:
        for pr in reversed(procs):
            pr.terminate()
        for pr in procs:
            try:
                pr.wait(20)
            except subprocess.TimeoutExpired:
                pr.kill()


def test_cores_are_shared_out_between_local_workers():
    assert sweep.plan_cpus(2, 1, [0, 1]) == {"0": [0], "1": [1]}
    assert sweep.plan_cpus(2, 0, [0, 1, 2, 3]) == {}                # the default: no pinning
    assert sweep.plan_cpus(2, 2, [0, 1, 2, 3, 4]) == {"0": [0, 1], "1": [2, 3]}
    assert sweep.plan_cpus(1, 1, [3, 5]) == {"0": [3]}
    with pytest.raises(sweep.GridError, match="need 4"):
        sweep.plan_cpus(2, 2, [0, 1])


def _child_cpus(pins):
    """On a worker: pin as run_task does, then ask a child process (as the session is) where it may run."""
    sweep._pin(pins)
    out = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_a_local_workers_session_runs_on_its_own_core():
    from dask.distributed import Client, LocalCluster
    cpus = sorted(os.sched_getaffinity(0))[:2]
    pins = sweep.plan_cpus(2, 1, cpus)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        workers = sorted(client.scheduler_info()["workers"].items(), key=lambda aw: str(aw[1]["name"]))
        got = [client.submit(_child_cpus, pins, workers=[addr], pure=False).result(timeout=60)
               for addr, _ in workers]
    assert got == [[cpus[0]], [cpus[1]]]
    assert sweep._pin(pins) is None                               # not on a worker: nothing pinned
