"""What a person sees from `micron session`, with real processes: on a terminal (a pseudo-terminal)
a live display that moves during the calibration and ends with the terminal restored; into a file
plain lines and no control codes; then `micron runs` over the two run folders they left.

One service set (started here, like `micron up`) serves both sessions: each session is its own
`micron session` process attaching to it, so the test pays for the processes' start once.
"""
from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from orchestrator.cli.launcher import Launcher, free_port
from orchestrator.cli.preflight import ROUTER_START_S
from orchestrator.cli.watch import wait_for_services
from tests.conftest import service_logs
from tests.e2e_helpers import ROOT, short_pattern

pytestmark = pytest.mark.slow
CONTROL = re.compile(r"\x1b|\r")
SESSION_S = 900      # a four-target quick session: 46-101 s here at load 35, over 300 s at load 90


def micron_cmd() -> list[str]:
    exe = ROOT / ".venv" / "bin" / "micron"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "orchestrator.cli"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rig")
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "MICRON_ZENOH_CONNECT": ep, "MICRON_ZENOH_LISTEN": ep,
           "MICRON_WEB_PORT": str(free_port()), "MICRON_FOXGLOVE_PORT": str(free_port()),
           "MICRON_SESSION_CONFIG": str(ROOT / "tests" / "session-short.yaml")}
    env.pop("MICRON_PROGRESS", None)
    saved = dict(os.environ)
    os.environ.update(env)
    # the display is under test, not the recording: no frames in it (~30 % of a session's CPU)
    launcher = Launcher(endpoint=ep, env={"MICRON_CLOCK": "accelerated", "MICRON_RECORD_EXCLUDE": "device/camera/**"},
                        log_dir=tmp / "logs")
    try:
        launcher.start(timeout_s=ROUTER_START_S)
        beats = wait_for_services(launcher.names(), ep, timeout_s=300)
        assert set(launcher.names()) <= set(beats), service_logs(tmp)
        yield {"env": env, "tmp": tmp, "runs": tmp / "runs", "pattern": short_pattern(tmp / "four.json")}
    finally:
        launcher.stop()
        os.environ.clear()
        os.environ.update(saved)


def session_args(rig, name: str, *extra: str) -> list[str]:
    return ["session", "--scenario", "clamped", "--seed", "3", "--pattern", str(rig["pattern"]),
            "--out", str(rig["runs"] / name), "--timeout", str(SESSION_S), *extra]


def run_in_pty(argv: list[str], env: dict, timeout_s: float = SESSION_S + 60) -> tuple[int, str]:
    """Run with stdout and stderr on a pseudo-terminal 120 columns wide; (exit code, all it wrote)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    proc = subprocess.Popen(argv, cwd=ROOT, env={**env, "TERM": "xterm-256color"}, stdin=subprocess.DEVNULL,
                            stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:        # EIO: the child closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        try:
            code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pytest.fail(f"micron session did not end within {timeout_s:.0f} s; it wrote:\n"
                        + b"".join(chunks).decode(errors="replace")[-2000:])
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    return code, b"".join(chunks).decode(errors="replace")


def test_session_on_a_terminal_shows_a_live_display_that_moves_during_calibration(rig):
    code, out = run_in_pty(micron_cmd() + session_args(rig, "20260101-000001-clamped-s3"), rig["env"])
    assert code == 0, out[-3000:] + service_logs(rig["tmp"])
    first_burn = re.search(r"\b[1-9]\d*/\d+ targets burnt", out)
    assert first_burn, out[-3000:]
    before = out[:first_burn.start()]
    counts = {int(n) for n in re.findall(r"\b(\d+)/\d+ tip samples", before)}
    assert len({n for n in counts if n > 0}) >= 5, sorted(counts)   # the display advanced 5+ times
    assert "\x1b[" in out                                          # it is a live display, not lines
    # finished cleanly: the cursor rich hid is shown again, then the row and the run's paths
    assert out.rfind("\x1b[?25h") > out.rfind("\x1b[?25l") >= 0
    tail = out[out.rfind("\x1b[?25h"):]
    assert re.search(r"clamped .* burnt 4/4", tail) and "run folder:" in tail and "micron runs replay" in tail


def test_session_into_a_file_writes_plain_lines_without_control_codes(rig, tmp_path):
    """Also the real-process check of `--algorithm paper` (this session runs the paper's pipeline): it
    reaches vision and the controller and is recorded in result.json and calibration.json."""
    log = tmp_path / "session.log"
    env = {**rig["env"], "MICRON_PROGRESS_INTERVAL_S": "2", "MICRON_RUNS_WARN_GB": "0.000001"}
    t0 = time.monotonic()
    run = rig["runs"] / "20260101-000002-clamped-s3"
    with open(log, "w") as f:
        proc = subprocess.run(micron_cmd() + session_args(rig, run.name, "--algorithm", "paper"), cwd=ROOT, env=env,
                              stdout=f, stderr=subprocess.STDOUT, timeout=SESSION_S + 60)
    wall = time.monotonic() - t0
    text = log.read_text()
    assert proc.returncode == 0, text[-3000:]
    assert not CONTROL.search(text), repr(text[:500])
    lines = text.splitlines()
    scan = [line for line in lines if line.startswith("calibrate   calibration scan")]
    assert scan and scan[-1].endswith("done"), lines
    assert any(re.search(r"\d+/\d+ tip samples \(\d+%\)", line) for line in scan)
    treat = [line for line in lines if line.startswith("treat       treatment")]
    assert any(re.search(r"/4 targets burnt .*mean error [\d.]+ um", line) for line in treat), lines
    # a steady, low rate: per activity its start, its end and at most one line per 2 s between
    activities = {line.split("  ")[0] for line in lines if re.match(r"^(calibrate|reconstruct|plan|treat|report|done|starting) ", line)}
    progress_lines = [line for line in lines if line.split("  ")[0] in activities]
    assert len(progress_lines) <= 2 * len(activities) + wall / 2.0 + 1, (len(progress_lines), wall, lines)
    assert any("micron runs clean" in line and "warning" in line for line in lines)   # over the tiny limit
    result = json.loads((run / "result.json").read_text())
    assert result["algorithm"] == "paper" and result["calibration"]["algorithm"] == "paper", result["calibration"]
    assert result["plane"]["algorithm"] == "paper" and result["plane"]["points"] == "stereo"
    assert json.loads((run / "calibration.json").read_text())["algorithm"] == "paper"
    assert any(re.search(r"clamped .* paper algorithm .*burnt 4/4", line) for line in lines), lines
    assert "treat program" in (text := (rig["tmp"] / "logs" / "controller.log").read_text()) \
        and "runs the paper algorithm (pd_base tip, kz 1, beam estimate vision)" in text


def test_runs_lists_shows_and_cleans_the_sessions_run_folders(rig):
    env, runs = rig["env"], rig["runs"]
    names = sorted(p.name for p in runs.iterdir())
    assert len(names) >= 2, names
    listed = subprocess.run(micron_cmd() + ["runs", "--dir", str(runs)], env=env, capture_output=True, text=True)
    assert listed.returncode == 0, listed.stderr
    for name in names:
        row = next(line for line in listed.stdout.splitlines() if name in line)
        assert "clamped" in row and "burnt 4/4" in row and (" MB" in row or " KB" in row), row
    shown = subprocess.run(micron_cmd() + ["runs", "--dir", str(runs), "show", "last"], env=env,
                           capture_output=True, text=True)
    assert shown.returncode == 0 and names[-1] in shown.stdout and "postop.png" in shown.stdout, shown.stdout
    assert "micron runs replay" in shown.stdout and "session.mcap" in shown.stdout
    clean = subprocess.run(micron_cmd() + ["runs", "--dir", str(runs), "clean", "--keep", "1"], env=env,
                           capture_output=True, text=True)
    assert clean.returncode == 0, clean.stderr
    assert [p.name for p in runs.iterdir()] == [names[-1]]
    assert re.search(rf"removed {len(names) - 1} of {len(names)} runs, freed [\d.]+ [KMG]?B; 1 left", clean.stdout)
