"""A short phantom session through every real process, with the tracker moving the targets."""
from __future__ import annotations

import json
import os

import protocol
import pytest
from orchestrator.cli.launcher import free_port
from protocol import messages as m
from services.recorder import reading
from orchestrator.bench import tracker_check as evaluate
from tests.e2e_helpers import ROOT, micron, short_pattern

pytestmark = pytest.mark.slow


def test_phantom_session_end_to_end(tmp_path):
    out = tmp_path / "run"
    ep = f"tcp/127.0.0.1:{free_port()}"
    # the quick calibration (the tracker's part starts after the plan), and the default frame format:
    # this is the suite's one session that records frames as a user's would
    env = dict(os.environ, MICRON_ZENOH_CONNECT=ep, MICRON_ZENOH_LISTEN=ep, MICRON_RECORD_FRAMES="webp",
               MICRON_SESSION_CONFIG=str(ROOT / "configs" / "session-quick.yaml"))
    pattern = short_pattern(tmp_path / "targets.json")
    proc = micron("session", "--scenario", "phantom", "--threshold-um", "100", "--seed", "2", "--pattern", str(pattern),
                  "--out", str(out), "--endpoint", ep, "--quiet", env=env)
    log_dir = out / "logs"
    logs = "\n".join(p.read_text()[-2000:] for p in sorted(log_dir.glob("*.log"))) if log_dir.exists() else ""
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}\n{logs}"
    result = json.loads((out / "result.json").read_text())
    s = result["summary"]
    assert s["planned"] == 4 and s["burnt"] == 4, s
    # how close the burns land is mostly the calibration's and the controller's business (a few px of
    # registration bias is ~100 um); what this test holds the tracker to is below
    assert s["mean_um"] < 150, s

    # one tracker pose for every left frame (the controller waits for them in lockstep)
    lefts, poses, encodings = set(), {}, set()
    for rec in reading.messages(out / "session.mcap",
                                topics=lambda t: t.endswith("device/camera/left") or t.endswith("tracker/pose")):
        if rec.topic.endswith("tracker/pose"):
            p = protocol.decode(rec.data, m.TrackerPose, rec.topic)
            poses[p.seq] = p
        else:
            frame = protocol.decode(rec.data, m.CameraFrame, rec.topic)
            lefts.add(frame.seq)
            encodings.add(frame.encoding)
    # (the recording may stop between a frame and its answer: only the last one may be missing)
    missing = sorted(q for q in lefts if q not in poses and q < max(lefts))
    print(f"phantom: {s}, {len(lefts)} left frames")
    assert len(lefts) > 200 and not missing, missing[:10]
    assert "webp" in encodings, encodings          # the default format (a backlogged frame is stored raw)

    # and over the treatment the targets moved by T_3d follow the true eye
    ev = evaluate.session(out)
    print(f"tracker: {ev}")
    assert ev["frames_after_plan"] >= 5
    assert ev["healthy_after_plan"] >= ev["frames_after_plan"] - 2
    assert ev["3d_rms_um"] < 50.0, ev
    assert ev["2d_rms_px"] < 3.0 and ev["2d_rms_deg"] < 1.0, ev
