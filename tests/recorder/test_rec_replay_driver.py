"""The replay driver plays a recording's device keys in stamp order, one period at a time."""
from __future__ import annotations

import numpy as np
import pytest

from protocol import messages as m
from services.device.driver import Commands, Result, State, make_driver
from services.device.drivers.replay import ReplayDriver
from tests.recorder.rec_helpers import frame, heartbeat, pose, state, write_timed

MS = 1_000_000


def _recording(path, n_poses=100, restart_at=None):
    """1 kHz poses, 30 Hz frame pairs, a laser event; log order a little off stamp order, as on a bus."""
    items = []
    for i in range(n_poses):
        items.append((i * 1e-3 + 2e-4, "device/asap/pose", pose(i * MS, i, x_mm=i * 0.001).encode()))
    for j, t in enumerate(range(0, n_poses, 33)):
        # right before left, and both after the next poses: the pairing and the reorder buffer handle it
        items.append((t * 1e-3 + 2.5e-3, "device/camera/right", frame(t * MS, j, "right").encode()))
        items.append((t * 1e-3 + 2.6e-3, "device/camera/left", frame(t * MS, j, "left").encode()))
    ev = m.LaserEvent(stamp_ns=50 * MS + 500, shot_id=1, target_id=3, fired=True, burn_id=0, pulse_ns=20 * MS,
                      refusals=[], check_error_um=5.0)
    items.append((0.0505, "device/laser/event", ev.encode()))
    items.append((0.01, "session/state", state("treat").encode()))      # not a device key: not played
    items.append((0.02, "vision/heartbeat", heartbeat().encode()))
    if restart_at is not None:  # a simulator reset: the device clock starts over at 0
        base = n_poses * 1e-3 + 0.1
        items += [(base + i * 1e-3, "device/asap/pose", pose(i * MS, 1000 + i).encode()) for i in range(restart_at)]
    return write_timed(path, sorted(items, key=lambda x: x[0]), chunk_size=8 * 1024)


def _run(driver, ticks):
    got = {"poses": [], "frames": [], "events": []}
    for _ in range(ticks):
        before = driver.stamp_ns
        r = driver.read(MS)
        for p in r.poses:
            assert before <= p.stamp_ns < before + MS or p.seq >= 1000  # the restart tick jumps back
        got["poses"] += r.poses
        got["frames"] += r.frames
        got["events"] += r.laser_events
    return got


def test_plays_recorded_poses_in_order(tmp_path):
    path = _recording(tmp_path / "dev.mcap")
    d = make_driver("replay")
    assert isinstance(d, ReplayDriver) and d.steppable
    assert d.configure({"path": str(path)}) is Result.OK, d.detail
    assert d.activate() is Result.OK and d.state is State.ACTIVE
    assert d.stamp_ns == 0
    got = _run(d, 120)
    assert [p.seq for p in got["poses"]] == list(range(100))
    assert [p.stamp_ns for p in got["poses"]] == [i * MS for i in range(100)]
    assert np.allclose([p.platform_p_mm[0] for p in got["poses"]], np.arange(100) * 0.001)
    assert [(l.camera, r.camera, l.seq, r.seq) for l, r in got["frames"]] == \
        [("left", "right", j, j) for j in range(4)]
    assert [e.target_id for e in got["events"]] == [3]
    assert d.stamp_ns == 120 * MS and d.finished
    # commands cannot move a recording; they are acknowledged and counted
    fire = m.LaserFire(stamp_ns=0, shot_id=1, target_id=1, beam_error_um=0.0)
    assert d.write(Commands(goal=None, fire=[fire])) is Result.OK
    st = d.status("realtime")
    assert st.driver == "replay" and not st.enabled and not st.laser_armed and "end of recording" in st.detail
    # a reset starts the recording over
    assert d.reset("clamped", 1) is Result.OK and d.stamp_ns == 0
    assert [p.seq for p in _run(d, 10)["poses"]] == list(range(10))
    d.finalize()
    assert d.state is State.FINALIZED


def test_configured_by_environment_and_refuses_without_file(tmp_path, monkeypatch):
    d = ReplayDriver()
    monkeypatch.delenv("MICRON_REPLAY_FILE", raising=False)
    assert d.configure({"scenario": "clamped", "seed": 1}) is Result.ERROR and "MICRON_REPLAY_FILE" in d.detail
    empty = write_timed(tmp_path / "nodev.mcap", [(0.0, "session/state", state("treat").encode())])
    assert ReplayDriver().configure({"path": str(empty)}) is Result.ERROR
    path = _recording(tmp_path / "dev.mcap", n_poses=10)
    monkeypatch.setenv("MICRON_REPLAY_FILE", str(path))
    d = ReplayDriver()
    assert d.configure({"scenario": "clamped", "seed": 1}) is Result.OK   # what the device node passes today
    d.activate()
    assert len(_run(d, 12)["poses"]) == 10
    with pytest.raises(Exception):
        ReplayDriver().read(MS)   # not active


def test_cut_short_recording_and_clock_restart(tmp_path):
    n = 1300  # a reset more than RESTART_NS (1 s) into the recording
    path = _recording(tmp_path / "dev.mcap", n_poses=n, restart_at=20)
    d = ReplayDriver()
    assert d.configure({"path": str(path)}) is Result.OK
    d.activate()
    got = _run(d, n + 40)
    seqs = [p.seq for p in got["poses"]]
    assert seqs == list(range(n)) + list(range(1000, 1020))   # the second clock plays after the first
    assert d.segments == 2
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    d2 = ReplayDriver()
    assert d2.configure({"path": str(cut)}) is Result.OK
    d2.activate()
    part = [p.seq for p in _run(d2, n + 40)["poses"]]
    assert 0 < len(part) < n and part == list(range(len(part)))


def test_device_node_serves_a_replay(without_acl, endpoint, launch, tmp_path):
    """`micron service hardware_sim --driver replay` with MICRON_REPLAY_FILE: subscribers see the poses."""
    import os
    import signal
    import subprocess
    import time

    import zenoh

    import protocol
    from orchestrator.cli.launcher import micron_argv
    from services import zconfig
    from tests.conftest import ROOT

    path = _recording(tmp_path / "dev.mcap", n_poses=1000)
    launch(only=[])
    got, status = [], []
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        s.declare_subscriber("micron/rig0/device/asap/pose",
                             lambda x: got.append(protocol.decode(x.payload.to_bytes(), m.AsapPose).seq))
        s.declare_subscriber("micron/rig0/device/status",
                             lambda x: status.append(protocol.decode(x.payload.to_bytes(), m.DeviceStatus)))
        env = dict(os.environ, MICRON_REPLAY_FILE=str(path))
        dev = subprocess.Popen(micron_argv(("micron", "service", "hardware_sim", "--driver", "replay")), env=env,
                               cwd=ROOT, stdout=open(tmp_path / "dev.log", "wb"), stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 20
            while len(got) < 1000 and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            dev.send_signal(signal.SIGTERM)
            dev.wait(10)
    assert got == list(range(1000)), (tmp_path / "dev.log").read_text()[-2000:]
    assert status and status[-1].driver == "replay" and status[-1].state == "active"
