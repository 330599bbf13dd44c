"""Replay: the Player's schedule (rate, offset, loop, key filter) without zenoh, then one real run
through a router where a plain subscriber measures the inter-arrival times."""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import threading
import time

import pytest
import scipy.stats
import zenoh

from services.recorder.keyexpr import KeyExprError, KeyFilter, matches
from services.recorder.player import Player
from tests.conftest import ROOT
from tests.recorder.rec_helpers import NS, heartbeat, key, pose, state, write_timed

TIMES_S = [0.0, 0.010, 0.030, 0.060, 0.100]


@pytest.fixture
def timed(tmp_path):
    items = [(t, "device/asap/pose", pose(int(t * 1e9), i).encode()) for i, t in enumerate(TIMES_S)]
    items += [(0.020, "session/state", state("treat").encode()), (0.050, "vision/heartbeat", heartbeat().encode())]
    return write_timed(tmp_path / "timed.mcap", sorted(items, key=lambda x: x[0]))


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_schedule_follows_log_time_scaled_by_rate(timed, rate):
    sched = list(Player(timed, rate=rate, keys=["device/**"]).schedule())
    assert [s.key for s in sched] == [key("device/asap/pose")] * len(TIMES_S)
    assert [s.at_s for s in sched] == pytest.approx([t / rate for t in TIMES_S], abs=1e-9)
    deltas = [b - a for a, b in zip(TIMES_S, TIMES_S[1:])]
    assert [s.delay_s for s in sched[1:]] == pytest.approx([d / rate for d in deltas], abs=1e-9)


def test_start_offset_and_loop(timed):
    sched = list(Player(timed, start_offset_s=0.025, keys=["device/asap/pose"]).schedule())
    assert [round(s.at_s, 6) for s in sched] == [0.005, 0.035, 0.075]   # from 0.025 s on
    two = list(Player(timed, keys=["**/pose"], loop=True, max_loops=2).schedule())
    assert len(two) == 2 * len(TIMES_S) and [s.loop for s in two].count(1) == len(TIMES_S)
    span = TIMES_S[-1]
    assert [s.at_s for s in two[len(TIMES_S):]] == pytest.approx([span + t for t in TIMES_S])
    assert all(b.at_s >= a.at_s for a, b in zip(two, two[1:]))


def test_key_filter_and_namespace_move(timed):
    every = list(Player(timed).schedule())
    assert len(every) == len(TIMES_S) + 2
    assert [s.key for s in Player(timed, keys=["session/*"]).schedule()] == [key("session/state")]
    assert [s.key for s in Player(timed, keys=[f"{NS}/*/heartbeat"]).schedule()] == [key("vision/heartbeat")]
    assert list(Player(timed, keys=["device/*"]).schedule()) == []        # `*` is one chunk
    assert len(list(Player(timed, keys=["device/**", "session/**"]).schedule())) == len(TIMES_S) + 1
    moved = list(Player(timed, keys=["session/state"], ns="micron/rig9").schedule())
    assert [s.key for s in moved] == ["micron/rig9/session/state"]
    with pytest.raises(KeyExprError):
        Player(timed, keys=["device//x"])


def test_play_sleeps_to_absolute_due_times(timed):
    now = [100.0]
    sent = []

    def sleep(dt):
        now[0] += dt

    stats = Player(timed, rate=2.0, keys=["device/**"]).play(lambda k, p: sent.append((now[0] - 100.0, k)),
                                                             clock=lambda: now[0], sleep=sleep)
    assert stats.published == len(TIMES_S)
    assert [t for t, _ in sent] == pytest.approx([t / 2 for t in TIMES_S], abs=1e-9)
    stop = threading.Event()
    stop.set()
    assert Player(timed).play(lambda k, p: None, stop=stop).published == 0


CASES = ["a/b/c", "a/*/c", "a/**", "**", "a/**/c", "*/b/*", "a/b", "a/b/c/**", "**/c", "a/$*b/c", "a/b$*/c",
         "x/**", "a/*", "*/*/*", "**/b/**", "a/**/b/**/c"]
KEYS = ["a/b/c", "a/bb/c", "a/x/b/c", "a/b", "a", "z/b/q", "a/b/c/d"]


def test_own_matcher_agrees_with_zenoh():
    for expr in CASES:
        for k in KEYS:
            assert matches(expr, k) == zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(k)), (expr, k)
    f = KeyFilter(include=["device/**"], exclude=["device/camera/*"], ns=NS)
    assert f(key("device/asap/pose")) and not f(key("device/camera/left")) and not f(key("session/state"))


def _micron() -> list[str]:
    exe = ROOT / ".venv/bin/micron"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "orchestrator.cli"]


def test_replay_through_a_router_keeps_the_timing(without_acl, endpoint, launch, tmp_path):
    """`micron replay` publishes; a plain zenoh subscriber sees the recorded gaps (scaled by rate)."""
    gap_s, n = 0.020, 40
    path = write_timed(tmp_path / "even.mcap",
                       [(i * gap_s, "device/asap/pose", pose(i * 20_000_000, i).encode()) for i in range(n)]
                       + [(0.001, "vision/heartbeat", heartbeat().encode())])
    launch(only=[])   # the router alone
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        for rate in (1.0, 2.0):
            arrivals: list[tuple[float, bytes]] = []
            sub = s.declare_subscriber(f"{NS}/device/**",
                                       lambda x: arrivals.append((time.monotonic(), x.payload.to_bytes())))
            time.sleep(0.3)  # the subscription reaches the router
            out = subprocess.run(_micron() + ["replay", str(path), "--rate", str(rate), "--keys", "device/**",
                                              "--live", "--endpoint", endpoint], capture_output=True, text=True,
                                 timeout=60, cwd=ROOT, env=dict(os.environ))
            assert out.returncode == 0, out.stderr
            deadline = time.monotonic() + 5
            while len(arrivals) < n and time.monotonic() < deadline:
                time.sleep(0.02)
            sub.undeclare()
            assert len(arrivals) == n, f"rate {rate}: {len(arrivals)} of {n}\n{out.stdout}{out.stderr}"
            gaps = [b[0] - a[0] for a, b in zip(arrivals, arrivals[1:])]
            want = gap_s / rate
            assert statistics.median(gaps) == pytest.approx(want, abs=0.003), gaps
            # the pace over the whole file: a robust slope, so one message held up by a loaded machine at
            # either end cannot fail it, while a player that drifts (relative sleeps) still does
            slope = scipy.stats.theilslopes([t for t, _ in arrivals]).slope
            assert slope == pytest.approx(want, rel=0.05), (slope, gaps)
            assert [p for _, p in arrivals] == [pose(i * 20_000_000, i).encode() for i in range(n)]


def test_offset_skips_chunks_and_a_cut_file_plays_its_whole_chunks(tmp_path):
    items = [(i * 0.001, "device/asap/pose", pose(i * 1_000_000, i).encode()) for i in range(3000)]
    path = write_timed(tmp_path / "long.mcap", items, chunk_size=8 * 1024)
    late = list(Player(path, start_offset_s=2.5).schedule())
    assert len(late) == 500 and late[0].at_s == pytest.approx(0.0) and late[-1].at_s == pytest.approx(0.499)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    part = list(Player(cut, rate=2.0).schedule())
    whole = list(Player(path, rate=2.0).schedule())
    assert 0 < len(part) < len(whole)
    assert [(s.at_s, s.payload) for s in part] == [(s.at_s, s.payload) for s in whole[: len(part)]]


def test_command_keys_are_left_out_unless_asked(tmp_path):
    from protocol import messages as m
    goal = m.Goal(stamp_ns=1, tip_mm=[0, 0, 0], rcm_mm=[0, 0, 5], offset_mm=[0, 0, 54], hold=False, commands=0).encode()
    fire = m.LaserFire(stamp_ns=2, shot_id=1, target_id=1, beam_error_um=3.0).encode()
    path = write_timed(tmp_path / "cmd.mcap", [(0.0, "device/cmd/goal", goal), (0.001, "device/cmd/laser", fire),
                                               (0.002, "session/cmd", b"x"), (0.003, "device/asap/pose",
                                                                                 pose(3).encode())])
    assert [s.key for s in Player(path).schedule()] == [key("device/asap/pose")]
    assert len(list(Player(path, commands=True).schedule())) == 4
    assert [s.key for s in Player(path, keys=["device/**"], commands=True).schedule()] == \
        [key("device/cmd/goal"), key("device/cmd/laser"), key("device/asap/pose")]


def test_replay_goes_to_its_own_namespace_and_keeps_commands_from_a_live_device(without_acl, endpoint, launch, tmp_path):
    from protocol import messages as m
    goal = m.Goal(stamp_ns=1, tip_mm=[0, 0, 0], rcm_mm=[0, 0, 5], offset_mm=[0, 0, 54], hold=False, commands=0)
    path = write_timed(tmp_path / "rec.mcap", [(0.0, "device/asap/pose", pose(0).encode()),
                                                (0.01, "device/cmd/goal", goal.encode())])
    launch(only=[])   # the router alone
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        heard: list[str] = []
        # everything but the router's own heartbeat and status, which it puts every second
        sub = s.declare_subscriber("**", lambda x: heard.append(str(x.key_expr))
                                   if not str(x.key_expr).startswith(f"{NS}/router/") else None)
        time.sleep(0.3)
        out = subprocess.run(_micron() + ["replay", str(path), "--endpoint", endpoint], capture_output=True,
                             text=True, timeout=60, cwd=ROOT, env=dict(os.environ))
        assert out.returncode == 0, out.stderr
        time.sleep(0.3)
        assert heard == [f"{NS}-replay/device/asap/pose"], heard      # not the live namespace, no command
        # a device that answers in the target namespace: commands are refused, nothing published
        hb = s.declare_publisher(f"{NS}/hardware_sim/heartbeat")
        stop = threading.Event()

        def beating():
            while not stop.is_set():
                hb.put(heartbeat("hardware_sim").encode())
                time.sleep(0.1)

        beat = threading.Thread(target=beating)
        beat.start()
        heard.clear()
        try:
            out = subprocess.run(_micron() + ["replay", str(path), "--live", "--commands", "--endpoint", endpoint],
                                 capture_output=True, text=True, timeout=60, cwd=ROOT, env=dict(os.environ))
        finally:
            stop.set()
            beat.join()
        assert out.returncode == 2 and "never replayed to a live device" in out.stderr, out.stderr
        assert not [k for k in heard if "/cmd/" in k or k.endswith("asap/pose")], heard
        sub.undeclare()
