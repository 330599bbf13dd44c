"""The recorder node as a real process behind a real router: a file per session, or one file until SIGTERM."""
from __future__ import annotations

import time

import msgpack
import zenoh

import protocol
from protocol import messages as m
from services import zconfig
from services.recorder import reading
from services.recorder.service import Recorder
from tests.conftest import service_logs
from tests.recorder.rec_helpers import NS, T0_NS, heartbeat, key, pose, state


def _wait_recorder(endpoint, tmp_path):
    from orchestrator.cli.watch import wait_for_services
    beats = wait_for_services(["recorder"], endpoint, timeout_s=30)
    assert "recorder" in beats, service_logs(tmp_path)


def _wait_file(path, tmp_path, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and reading.info(path).complete:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} not closed\n{service_logs(tmp_path)}")


def test_a_file_per_session(without_acl, endpoint, launch, tmp_path):
    launch(only=["recorder"], env={"MICRON_RECORD_SKIP_LIVENESS": "1"})
    _wait_recorder(endpoint, tmp_path)
    out_dir = tmp_path / "run1"
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        put = lambda rel, msg: s.put(key(rel), msg.encode() if isinstance(msg, m.Message) else msg)
        put("device/asap/pose", pose(0, 0))                       # before the session: not recorded
        put("session/state", state("idle"))
        time.sleep(0.2)
        put("session/state", state("calibrate", str(out_dir)))
        for i in range(200):
            put("device/asap/pose", pose(i * 1_000_000, i))
        put("vision/heartbeat", heartbeat())                      # liveness skipped by configuration
        put("device/odd/key", b"\xc1raw")                         # recorded as it came
        put("sim/truth/burn", b"\xc1truth")                       # truth is scoring's: never heard
        put("session/state", state("treat", str(out_dir)))
        put("session/state", state("done", str(out_dir)))
        time.sleep(0.3)
        put("device/asap/pose", pose(10**9, 999))                 # after the session: not recorded
        path = out_dir / "session.mcap"
        _wait_file(path, tmp_path)
    recs = list(reading.messages(path))
    topics = [r.topic for r in recs]
    assert topics[0] == key("session/state") and topics[-1] == key("session/state")
    states = [protocol.decode(r.data, m.SessionState).phase for r in recs if r.topic == key("session/state")]
    assert states == ["calibrate", "treat", "done"]
    seqs = [protocol.decode(r.data, m.AsapPose).seq for r in recs if r.topic == key("device/asap/pose")]
    assert seqs == list(range(200))
    assert key("vision/heartbeat") not in topics and key("recorder/heartbeat") not in topics
    assert [r.data for r in recs if r.topic == key("device/odd/key")] == [b"\xc1raw"]
    assert not [t for t in topics if "/sim/truth/" in t]
    poses = [r for r in recs if r.topic == key("device/asap/pose")]
    assert [r.publish_time_ns for r in poses] == [i * 1_000_000 for i in range(200)]   # the device stamps
    assert all(abs(r.log_time_ns - time.time_ns()) < 60e9 for r in poses)           # receive time, wall clock


def test_out_file_until_sigterm(without_acl, endpoint, launch, tmp_path):
    out = tmp_path / "all.mcap"
    la = launch(only=["recorder"], env={"MICRON_RECORD_OUT": str(out)})
    _wait_recorder(endpoint, tmp_path)
    stats = {}
    others = [0]   # what the recorder records besides: its own heartbeats and statuses, vision/status
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        sub = s.declare_subscriber(f"{NS}/recorder/status",
                                   lambda x: stats.update(msgpack.unpackb(x.payload.to_bytes())["stats"]))
        every = s.declare_subscriber(f"{NS}/**", lambda x: others.__setitem__(
            0, others[0] + (not str(x.key_expr).endswith("/device/asap/pose"))))
        for i in range(300):
            s.put(key("device/asap/pose"), pose(i * 1_000_000, i).encode())
        s.put(key("vision/status"), b"\xc1once")   # meets two of its subscriptions (vision/**, */status)
        deadline = time.monotonic() + 10
        # every pose in: with the recorder's own heartbeats counted in the 300, it was stopped with poses
        # still in flight (282 of 300 in a loaded CI run)
        while stats.get("messages", 0) < 300 + others[0] and time.monotonic() < deadline:
            time.sleep(0.1)
        sub.undeclare()
        every.undeclare()
    assert stats.get("file") == str(out) and stats["messages"] >= 300 and stats["bytes"] > 0, stats
    codes = la.stop()          # SIGTERM: the file gets its footer
    assert codes["recorder"] == 0, service_logs(tmp_path)
    got = reading.info(out)
    assert got.complete
    assert got.channels[key("device/asap/pose")].messages == 300
    assert got.channels[key("vision/status")].messages == 1   # one sample, one record
    assert key("recorder/heartbeat") in got.channels    # every key by default, its own liveness too


def test_session_logic_without_zenoh(tmp_path):
    """Recorder core: a restart mid-session never overwrites; a new out_dir closes the old file."""
    rec = Recorder(NS)
    d1, d2 = tmp_path / "a", tmp_path / "b"
    (d1).mkdir()
    (d1 / "session.mcap").write_bytes(b"earlier")
    t = T0_NS
    rec.on_sample(key("session/state"), state("plan", str(d1)).encode(), t)   # joined late: still records
    rec.on_sample(key("device/asap/pose"), pose(1).encode(), t + 1)
    rec.on_sample(key("session/state"), state("calibrate", str(d2)).encode(), t + 2)
    rec.on_sample(key("session/state"), b"\xc1broken", t + 3)               # rejected, still recorded
    rec.on_sample(key("session/state"), state("aborted", str(d2)).encode(), t + 4)
    rec.on_sample(key("device/asap/pose"), pose(2).encode(), t + 5)        # no session: dropped
    assert (d1 / "session.mcap").read_bytes() == b"earlier"
    assert reading.counts(d1 / "session-1.mcap") == {key("session/state"): 1, key("device/asap/pose"): 1}
    assert reading.counts(d2 / "session.mcap") == {key("session/state"): 3}
    assert rec.stats()["idle"] == 1 and rec.stats()["files"] == 2 and rec.rec is None


def test_unwritable_out_dir_is_reported_once(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("a file where a directory should be")
    rec = Recorder(NS)
    for i in range(3):  # the orchestrator repeats its state at 2 Hz
        rec.on_sample(key("session/state"), state("treat", str(blocker / "run")).encode(), T0_NS + i)
    assert rec.rec is None and "cannot record" in rec.stats()["error"] and rec.stats()["files"] == 0
    assert sum("cannot record" in r.getMessage() for r in caplog.records) == 1
    rec.on_sample(key("session/state"), state("treat", str(tmp_path / "ok")).encode(), T0_NS + 9)
    assert rec.rec is not None
    rec.close()
