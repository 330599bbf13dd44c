"""`micron bench latency` on a recording whose delays are known."""
import json

import numpy as np

from orchestrator import cli
from orchestrator.bench.latency import analyse
from protocol import messages as m
from services.recorder.mcap_writer import SessionRecorder
from tests.recorder.rec_helpers import NS, pose

T0 = 1_700_000_000_000_000_000


def _goal(stamp):
    z = np.zeros(3)
    return m.Goal(stamp_ns=stamp, tip_mm=z, rcm_mm=z, offset_mm=np.array([0, 0, 1.0]), hold=True, commands=0)



def _write(path, late_every=0, first_stamp=5_000_000_000, wall_per_tick_ns=1_000_000):
    """1 s of real time: poses every ms delivered in 0.2 ms and answered 0.3 ms later (0.5 ms from the
    stamp), one in `late_every` answered 1.5 ms after the stamp; frames every 33 ms arrive 2 ms after
    exposure, their vision result 6 ms after exposure (stamped with the frames' stamp)."""
    events = []
    for i in range(1000):
        s = first_stamp + i * 1_000_000
        w = first_stamp + i * wall_per_tick_ns      # when the device ran the tick, on the wall clock
        events.append((w + 200_000, "device/asap/pose", pose(s, i).encode()))
        late = late_every and i % late_every == 0
        events.append((w + (1_500_000 if late else 500_000), "device/cmd/goal", _goal(s).encode()))
        if i % 33 == 0:
            f = m.CameraFrame(stamp_ns=s, seq=i // 33, camera="left", width_px=2, height_px=1, encoding="bgr8",
                              data=bytes(6))
            events.append((w + 2_000_000, "device/camera/left", f.encode()))
            events.append((w + 6_000_000, "vision/result", _result(s, i // 33)))
    with SessionRecorder(path, metadata={"namespace": NS}) as rec:
        for t, rel, payload in sorted(events, key=lambda e: e[0]):
            rec.write(f"{NS}/{rel}", payload, T0 + t)
    return path


def _result(stamp, seq):
    # a VisionResult as the recorder sees it: only its schema and stamp matter here
    import msgpack
    return msgpack.packb({"schema": "micron.VisionResult", "stamp_ns": stamp, "seq": seq})


def test_latencies_and_misses(tmp_path, capsys):
    r = analyse(_write(tmp_path / "a.mcap", late_every=100))
    assert r.poses == 1000 and r.frames == 31 and r.clock == "realtime"
    assert abs(r.pose_to_goal.p50_ms - 0.3) < 1e-6 and abs(r.pose_to_goal.max_ms - 1.3) < 1e-6
    # exposure is placed at the fastest pose delivery (0.2 ms here) after the stamp: low by that much
    assert abs(r.frame_to_vision.p50_ms - 5.8) < 1e-6
    # the first goal after the result (6.5 ms after the stamp: the next pose's answer)
    assert abs(r.frame_to_goal.p50_ms - 6.3) < 1e-6 and abs(r.vision_to_goal.p50_ms - 0.5) < 1e-6
    assert r.deadline_misses == 10 and r.goals_missing == 0
    assert abs(r.device_pace - 1.0) < 1e-9
    assert cli.main(["bench", "latency", str(tmp_path / "a.mcap"), "--json", str(tmp_path / "l.json")]) == 0
    out = capsys.readouterr().out
    assert "frame -> controller goal" in out and "1 kHz deadline misses: 10 of 1000 poses (1.00 %" in out
    assert json.loads((tmp_path / "l.json").read_text())["deadline_misses"] == 10


def test_unanswered_poses_are_misses(tmp_path):
    p = _write(tmp_path / "b.mcap")
    r = analyse(p)
    assert r.deadline_misses == 0 and r.pose_to_goal.n == 1000
    assert cli.main(["bench", "latency", str(tmp_path / "nothing.mcap")]) == 2


def test_a_device_behind_the_wall_clock(tmp_path, capsys):
    """A starved device runs a tick every 2 wall ms: its lag is its pace, not the pipeline's latency."""
    r = analyse(_write(tmp_path / "c.mcap", late_every=100, wall_per_tick_ns=2_000_000))
    assert abs(r.device_pace - 0.5) < 1e-9 and abs(r.worst_pose_gap_ms - 2.0) < 1e-9
    assert abs(r.frame_to_vision.p50_ms - 5.8) < 1e-6 and abs(r.frame_to_vision.max_ms - 5.8) < 1e-6
    # a goal 1.5 ms after its pose is now before the next pose (2 ms on): on time
    assert r.deadline_misses == 0
    assert cli.main(["bench", "latency", str(tmp_path / "c.mcap")]) == 0
    assert "device pace: 0.500 device s per wall s" in capsys.readouterr().out
