"""The progress display's pure parts: the time-left estimate, plain lines at a bounded rate, and the
orchestrator's counting of samples inside a program's window."""
from __future__ import annotations

import io
import re

import numpy as np

from orchestrator.cli.progress import Progress, RateEstimate, format_duration
from orchestrator.session_progress import ProgressTracker
from protocol import messages as m

ANSI = re.compile(r"\x1b\[|\r")


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_rate_estimate_time_left_follows_the_recent_rate():
    est = RateEstimate(window_s=10.0)
    assert est.remaining_s(100) is None           # one sample: no rate yet
    for t in range(0, 11):
        est.add(float(t), 2.0 * t)                # 2 per second
    assert abs(est.remaining_s(100) - (100 - 20) / 2.0) < 1e-9
    for t in range(11, 31):
        est.add(float(t), 20 + 4.0 * (t - 10))    # faster: the window forgets the old rate
    assert abs(est.remaining_s(200) - (200 - 100) / 4.0) < 1e-9
    est.add(31.0, 5.0)                             # counted again from zero: no stale rate
    assert est.remaining_s(200) is None
    assert format_duration(75) == "1:15" and format_duration(3725) == "1:02:05" and format_duration(None) == "--:--"


def test_plain_progress_is_bounded_in_rate_and_free_of_control_codes():
    out, clock = io.StringIO(), Clock()
    with Progress(stream=out, mode="plain", interval_s=5.0, clock=clock) as p:
        for i in range(101):                       # 100 updates over 50 s
            clock.t = 0.5 * i
            p.update("scan", "calibrate   calibration scan", i, 100, "tip samples")
        clock.t = 51.0
        p.update("treat", "treat       treatment", 3, 32, "targets burnt", "mean error 11.0 um")
    lines = out.getvalue().splitlines()
    assert not ANSI.search(out.getvalue())
    scan = [line for line in lines if "calibration scan" in line]
    # the start, at most one per 5 s over 50 s, and the finish
    assert 3 <= len(scan) <= 1 + 11 + 1, lines
    assert scan[0].startswith("calibrate   calibration scan")
    assert "100/100 tip samples (100%)" in scan[-1] and scan[-1].endswith("done")
    assert any("left" in line for line in scan[1:-1])   # the estimate is shown while it runs
    assert lines[-1].startswith("treat       treatment  3/32 targets burnt (9%)  mean error 11.0 um")


def test_live_progress_writes_a_rich_display():
    out = io.StringIO()
    out.isatty = lambda: True
    with Progress(stream=out, mode="live") as p:
        p.update("scan", "calibrate   calibration scan", 10, 100, "tip samples")
        p.update("scan", "calibrate   calibration scan", 50, 100, "tip samples")
    text = out.getvalue()
    assert "calibration scan" in text and "50/100 tip samples" in text


def _result(stamp_ns: int, tip: bool, beam: bool) -> m.VisionResult:
    z2, z3 = np.zeros(2), np.zeros(3)
    return m.VisionResult(stamp_ns=stamp_ns, seq=0, beam_left_px=z2, beam_right_px=z2, beam_valid=beam,
                          beam_reason="ok", beam_mm=z3, tip_left_px=z2, tip_right_px=z2, tip_valid=tip, tip_mm=z3,
                          calibrated=False, processing_ns=0)


def _ctrl(program_id: int, start_ns: int, kind: str = "trajectory", burns: int = 0, planned: int = 0):
    z3 = np.zeros(3)
    return m.ControllerState(stamp_ns=0, program_id=program_id, kind=kind, done=False, target_index=-1,
                             burns_done=burns, planned=planned, beam_error_um=-1.0, d_tip_mm=-1.0, armed=False,
                             beam_mm=z3, tip_mm=z3, axis=z3, platform_p_mm=z3, platform_q_xyzw=np.array([0, 0, 0, 1.0]),
                             program_start_ns=start_ns, goal_mode="", fault="", refusals={}, burnt_ids=[])


def test_tracker_counts_tip_samples_inside_the_program_window_against_the_measured_frame_rate():
    tr = ProgressTracker()
    tr.begin("calibration scan", "tip samples", "tip", duration_s=5.0, program_id=7)
    period = 33_333_333
    for i in range(60):                                 # 2 s of frames at 30 Hz, one in 4 without a tip
        tr.on_vision(_result(i * period, tip=(i % 4 != 0), beam=False))
    assert tr.counts(None) == (0.0, 150.0)              # program not started: nothing counted yet
    done, total = tr.counts(_ctrl(7, start_ns=30 * period))
    assert total == 150.0                                # 5 s at the measured 30 Hz
    assert done == sum(1 for i in range(30, 60) if i % 4 != 0)
    assert tr.counts(_ctrl(6, start_ns=0))[0] == 0.0     # another program's state: not this window
    snap = tr.snapshot(1, "/x", "calibrate", _ctrl(7, start_ns=30 * period), -1.0)
    assert (snap.activity, snap.unit, snap.done, snap.total) == ("calibration scan", "tip samples", done, 150.0)
    tr.begin("treatment", "targets burnt", total=32)
    assert tr.counts(_ctrl(8, 0, kind="treat", burns=5, planned=32)) == (5.0, 32.0)


def test_terminal_monitor_shows_the_sessions_current_activity():
    from rich.console import Console

    from services.monitor.model import KEYS, MonitorModel
    from services.monitor.tui import session_table

    assert "session/progress" in KEYS
    model = MonitorModel()
    model.on_message(m.SessionState(stamp_ns=1, phase="calibrate", scenario="clamped", seed=1, threshold_um=100.0,
                                    planned=0, burnt=0, running_mean_um=-1.0, out_dir="/r", detail=""))
    model.on_message(m.SessionProgress(stamp_ns=1, out_dir="/r", phase="calibrate", activity="calibration scan",
                                       unit="tip samples", done=120.0, total=450.0, error_um=-1.0, note=""))
    console = Console(width=120, record=True)
    console.print(session_table(model))
    assert "calibration scan 120/450 tip samples" in console.export_text()
