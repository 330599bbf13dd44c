"""A short accelerated session through every real process: calibrate, reconstruct, plan, treat, report."""
from __future__ import annotations

import json
import os

import pytest

from orchestrator.cli.launcher import free_port
from tests.e2e_helpers import ROOT, micron, short_pattern

pytestmark = pytest.mark.slow


def run(tmp_path, name: str, *extra: str, env_extra: dict | None = None):
    out = tmp_path / name
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, MICRON_ZENOH_CONNECT=ep, MICRON_ZENOH_LISTEN=ep,
               MICRON_SESSION_CONFIG=str(ROOT / "tests" / "session-short.yaml"), **(env_extra or {}))
    pattern = short_pattern(tmp_path / "targets.json")
    proc = micron("session", "--scenario", "clamped", "--threshold-um", "100", "--seed", "3", "--pattern", str(pattern),
                  "--out", str(out), "--endpoint", ep, "--quiet", *extra, env=env)
    logs = "\n".join(p.read_text()[-2000:] for p in sorted((out / "logs").glob("*.log"))) if (out / "logs").exists() else ""
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}\n{logs}"
    return out, json.loads((out / "result.json").read_text()), proc.stdout


def test_short_session_end_to_end_is_deterministic(tmp_path):
    out, result, stdout = run(tmp_path, "a", env_extra={"MICRON_CONTROLLER_IN_DEVICE": "0"})
    s = result["summary"]
    assert s["planned"] == 4 and s["burnt"] == 4
    # within the threshold plus the spread (a short calibration leaves up to ~70 um of offset error)
    assert s["mean_um"] < 100 + 70 and s["max_um"] < 200
    assert result["image_summary"]["burnt"] == 4
    assert abs(result["image_summary"]["mean_um"] - s["mean_um"]) < 15
    assert all(t["error_um"] is not None for t in result["targets"])
    assert "burnt 4/4" in stdout and "mean" in stdout
    for name in ("calibration.json", "session.mcap", "truth.mcap", "postop.png", "result.json"):
        assert (out / name).exists(), name
    # the recorder never hears truth; scoring keeps what it read, burns included, in truth.mcap
    from services.recorder import reading
    assert not [t for t in reading.counts(out / "session.mcap") if "/sim/truth/" in t]
    truth = reading.counts(out / "truth.mcap")
    assert set(truth) == {f"micron/rig0/sim/truth/{k}" for k in ("state", "burn", "postop")}, truth
    assert truth["micron/rig0/sim/truth/burn"] == 4 and truth["micron/rig0/sim/truth/state"] > 100, truth
    # vision found the burns in the live frames after their pulses, where the simulator made them (the
    # last two pulses end within ~80 ms of the treatment, and its frames with it)
    import numpy as np

    import protocol
    from protocol import messages as m
    made = {protocol.decode(r.data, m.SimBurn, r.topic).target_id: protocol.decode(r.data, m.SimBurn, r.topic).center_mm
            for r in reading.run_messages(out, topics=lambda t: t.endswith("sim/truth/burn"))}
    seen = [b for r in reading.run_messages(out, topics=lambda t: t.endswith("vision/result"))
            for b in protocol.decode(r.data, m.VisionResult, r.topic).burns]
    assert len(seen) >= 2 and all(np.linalg.norm(b.burn_mm - made[b.target_id]) < 0.06 for b in seen), seen
    assert result["photo_summary"]["true_centres"]["burnt"] == 4
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["reprojection_after_px"] < cal["reprojection_before_px"]
    # lockstep: the same seed gives the same session, bit for bit, with the controller in its own process
    # or in the device's (MICRON_CONTROLLER_IN_DEVICE): the same commands on the keys, tick for tick
    out_b, again, _ = run(tmp_path, "b", env_extra={"MICRON_CONTROLLER_IN_DEVICE": "1"})
    assert (out / "logs" / "controller.log").exists() and not (out_b / "logs" / "controller.log").exists()
    assert [t["burn_mm"] for t in again["targets"]] == [t["burn_mm"] for t in result["targets"]]
    assert again["summary"] == result["summary"]

    def commands(run_dir):
        return [(r.topic, r.data) for r in reading.run_messages(run_dir, topics=lambda t: "/device/cmd/" in t
                                                                   and not t.endswith(("permit", "plan")))]
    sent, sent_b = commands(out), commands(out_b)
    assert len(sent) > 1000 and sent_b == sent
