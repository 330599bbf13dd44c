"""Abort through the live orchestrator service, from each phase that lasts long enough to be caught.

The session is driven only by `session/cmd` (as a monitor would), on the real processes. After each
abort: the session's state is `aborted`, the orchestrator's first word to the device after the
command is a disable (laser disarmed), the device then reports the laser disarmed and stays so
(a controller's arm still in flight is vetoed), and `result.json` records the abort. `plan` lasts milliseconds (a computation, no motion), so it cannot
be caught from outside; its abort is covered by the pure phase machine
(tests/orchestrator/test_orchestrator_phases.py), like every other phase's.
"""
from __future__ import annotations

import json
import threading
import time

import pytest

import protocol
from orchestrator.cli.launcher import Launcher, free_port
from orchestrator.cli.watch import wait_for_services
from protocol import keys as K
from protocol import messages as m
from services import zconfig
from tests.e2e_helpers import ROOT, short_pattern

pytestmark = pytest.mark.slow
SERVICES = ["hardware_sim", "vision", "controller", "orchestrator", "scoring"]


class Watch:
    def __init__(self, session):
        self.lock = threading.Lock()
        self.states: list[m.SessionState] = []
        self.permits: list[tuple[float, m.SessionPermit]] = []
        self.devices: list[tuple[float, m.DeviceStatus]] = []
        self.subs = [session.declare_subscriber(K.key("session/state"), self._cb(m.SessionState, self.states, False)),
                     session.declare_subscriber(K.key("device/cmd/permit"), self._cb(m.SessionPermit, self.permits, True)),
                     session.declare_subscriber(K.key("device/status"), self._cb(m.DeviceStatus, self.devices, True))]

    def _cb(self, cls, store, stamped):
        def cb(sample):
            msg = protocol.decode(sample.payload.to_bytes(), cls, str(sample.key_expr))
            with self.lock:
                store.append((time.monotonic(), msg) if stamped else msg)
        return cb

    def phase(self, out_dir: str) -> str | None:
        with self.lock:
            mine = [s for s in self.states if s.out_dir == out_dir]
        return mine[-1].phase if mine else None

    def wait(self, pred, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.02)
        return False


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    base = tmp_path_factory.mktemp("abort")
    ep = f"tcp/127.0.0.1:{free_port()}"
    launcher = Launcher(endpoint=ep, only=SERVICES, log_dir=base / "logs",
                        env={"MICRON_SESSION_CONFIG": str(ROOT / "configs" / "session-quick.yaml"),
                             "MICRON_RUNS_DIR": str(base / "runs")})
    launcher.start()
    try:
        beats = wait_for_services(SERVICES, ep, timeout_s=60)
        assert set(SERVICES) <= set(beats), f"silent: {set(SERVICES) - set(beats)}"
        # commands as the operator's `cli`; the arming is watched as a `monitor` (the router lets cli
        # write session/cmd but not read the device's channels)
        with zconfig.open_client(ep) as s, zconfig.open_client(ep, identity="monitor") as viewer:
            yield s, Watch(viewer), base, ep
    finally:
        launcher.stop()


@pytest.mark.parametrize("phase", ["calibrate", "reconstruct", "treat", "paused"])
def test_abort_from_phase_disables_the_laser_first(rig, phase):
    session, watch, base, _ = rig
    out = str(base / f"run-{phase}")
    pattern = short_pattern(base / "targets.json")
    cmd = lambda c, **kw: session.put(K.key("session/cmd"), m.SessionCommand(
        command=c, scenario="clamped", threshold_um=100.0, rate_hz=1.0, seed=5, pattern=str(pattern),
        out_dir=out, request_id=int(time.time_ns() & 0xFFFFFFFF), until="", **kw).encode())
    cmd("start")
    target = "reconstruct" if phase == "paused" else phase
    assert watch.wait(lambda: watch.phase(out) == target, 120), f"never reached {target}: {watch.phase(out)}"
    if phase == "paused":
        cmd("pause")
        assert watch.wait(lambda: watch.phase(out) == "paused", 10), watch.phase(out)
    t_abort = time.monotonic()
    cmd("abort")
    assert watch.wait(lambda: watch.phase(out) == "aborted", 30), f"not aborted: {watch.phase(out)}"
    # the orchestrator withdraws the permit (at most a renewal already in flight before it), and never
    # permits again; the withdrawal travels on its own key, so it may come after the phase
    mine = lambda: [e for t, e in list(watch.permits) if t >= t_abort]
    assert watch.wait(lambda: any(not e.permitted for e in mine()), 10), f"no permit withdrawal after the abort: {mine()}"
    # the device goes disarmed and stays so, whatever a controller still in flight asks for
    assert watch.wait(lambda: any(t > t_abort and not d.laser_armed for t, d in list(watch.devices)), 10)
    time.sleep(1.5)
    permits = mine()
    withdrawn = [i for i, e in enumerate(permits) if not e.permitted]
    assert withdrawn[0] <= 1 and all(not e.permitted for e in permits[withdrawn[0]:]), permits
    with watch.lock:
        statuses = [d for t, d in watch.devices if t > t_abort]
    first = next(i for i, d in enumerate(statuses) if not d.laser_armed)
    assert not any(d.laser_armed for d in statuses[first:]), statuses
    result = json.loads((base / f"run-{phase}" / "result.json").read_text())
    assert "aborted" in result and result["status"] != 0, result


def test_a_second_client_is_told_the_rig_is_busy_and_aborts_nothing(rig):
    """`micron session` against a service set already running a session: it says so at once and
    starts nothing; its timeout must not abort the other session (it used to follow the other
    session's progress and, on its own timeout, send an abort that hit it)."""
    from orchestrator.cli.session import SessionRun
    session, watch, base, ep = rig
    out = str(base / "run-first")
    pattern = short_pattern(base / "targets.json")
    start = lambda o: m.SessionCommand(command="start", scenario="clamped", threshold_um=100.0, rate_hz=1.0,
                                       seed=6, pattern=str(pattern), out_dir=o, request_id=7, until="")
    session.put(K.key("session/cmd"), start(out).encode())
    assert watch.wait(lambda: watch.phase(out) == "calibrate", 120), watch.phase(out)
    t0 = time.monotonic()
    second = SessionRun(ep, quiet=True)
    assert second.run(start(str(base / "run-second")), timeout_s=2.0) == "busy"
    assert time.monotonic() - t0 < 5.0
    assert second.state.out_dir == out
    time.sleep(1.0)
    assert watch.phase(out) == "calibrate"          # still running: nothing aborted it
    assert watch.phase(str(base / "run-second")) is None
    session.put(K.key("session/cmd"), m.SessionCommand(
        command="abort", scenario="", threshold_um=0.0, rate_hz=0.0, seed=0, pattern="", out_dir=out,
        request_id=8, until="").encode())
    assert watch.wait(lambda: watch.phase(out) == "aborted", 30), watch.phase(out)
