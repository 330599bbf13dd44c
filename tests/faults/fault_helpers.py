"""What the fault tests share: a rig of real processes, a watch on the device keys, one session with a
fault injected in its treatment, and the table of what each fault did."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import zenoh

import protocol
from protocol import graph as svc
from orchestrator.cli.launcher import Launcher, free_port, micron_argv
from orchestrator.cli.watch import wait_for_services
from protocol import keys as K
from protocol import messages as m
from services import zconfig
from services.recorder import reading
from tests.e2e_helpers import ROOT

RIG = ["hardware_sim", "vision", "tracker", "controller", "orchestrator", "recorder"]

# the lockstep rig's sessions calibrate on the short config: they burn the clamped slide, and lockstep makes
# them independent of the machine's load. In real time a starved machine drops frames from that short scan
# (CI burnt 2 in 130 s), and a tracked phantom never came under the threshold after it: the real-time rig
# and the phantom's faults run on the quick session's calibration
SHORT_CONFIG = ROOT / "tests" / "session-short.yaml"
QUICK_CONFIG = ROOT / "configs" / "session-quick.yaml"


class Watch:
    """What a test needs to time a fault: the latest device stamp, the arming, the laser's events."""

    def __init__(self, session: zenoh.Session):
        self.lock = threading.Lock()
        self.stamp = 0
        self.statuses: list[tuple[float, m.DeviceStatus]] = []
        self.events: list[m.LaserEvent] = []
        self.states: list[m.SessionState] = []
        self.fires: list[m.LaserFire] = []
        self.rejected: dict[str, int] = {}
        self.subs = [
            session.declare_subscriber(K.key("device/asap/pose"), self._pose),
            session.declare_subscriber(K.key("device/status"), self._cb(m.DeviceStatus, self.statuses, True)),
            session.declare_subscriber(K.key("device/laser/event"), self._cb(m.LaserEvent, self.events, False)),
            session.declare_subscriber(K.key("session/state"), self._cb(m.SessionState, self.states, False)),
            session.declare_subscriber(K.key("device/cmd/laser"), self._cb(m.LaserFire, self.fires, False)),
            session.declare_subscriber(K.key("controller/status"), self._status),
        ]

    def _pose(self, sample) -> None:
        pose = protocol.decode(sample.payload.to_bytes(), m.AsapPose)
        with self.lock:
            self.stamp = max(self.stamp, pose.stamp_ns) if pose.stamp_ns >= self.stamp - 10**9 else pose.stamp_ns

    def _status(self, sample) -> None:
        st = protocol.decode(sample.payload.to_bytes(), m.ServiceStatus)
        with self.lock:
            self.rejected = dict(st.rejected_by_key)

    def _cb(self, cls, store, stamped):
        def cb(sample):
            msg = protocol.decode(sample.payload.to_bytes(), cls)
            with self.lock:
                store.append((time.monotonic(), msg) if stamped else msg)
        return cb

    def burns(self) -> list[m.LaserEvent]:
        with self.lock:
            return [e for e in self.events if e.fired]

    def wait(self, pred, timeout_s: float, step_s: float = 0.01) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(step_s)
        return False


class Rig:
    """The rig with the router's access control off: these tests are about what the device does when
    a message gets past the router (a compromised controller or orchestrator, a forged stamp), so the
    forgeries must reach it. That the router drops them is tests/security's part."""

    def __init__(self, base: Path, clock: str):
        self.base, self.ep = base, f"tcp/127.0.0.1:{free_port()}"
        self.config = SHORT_CONFIG if clock == "accelerated" else QUICK_CONFIG
        self._security = os.environ.get("MICRON_SECURITY")
        os.environ["MICRON_SECURITY"] = "off"     # this process's clients too (the watch, the forgers)
        self.launcher = Launcher(endpoint=self.ep, only=RIG, log_dir=base / "logs",
                                 env={"MICRON_SECURITY": "off", "MICRON_CLOCK": clock, "MICRON_SCENARIO": "clamped",
                                      "MICRON_SESSION_CONFIG": str(self.config),
                                      "MICRON_RECORD_FAIL_WHEN": str(base / "disk-full"),
                                      # what the faults do to a recording is read from its other keys;
                                      # frames were ~30 % of a session's CPU (the recorder compressing them)
                                      "MICRON_RECORD_EXCLUDE": "device/camera/**"})
        self.calibrations: dict[tuple[str, str], Path] = {}   # (scenario, session config) -> calibration.json
        self.launcher.start(timeout_s=60.0)   # a loaded machine starts the router slowly
        self.ready(RIG)
        self.session = zconfig.open_client(self.ep)
        self.watch = Watch(self.session)

    def ready(self, names) -> None:
        beats = wait_for_services(list(names), self.ep, timeout_s=120)
        assert set(names) <= set(beats), f"silent: {set(names) - set(beats)}"

    def kill(self, name: str) -> None:
        self.launcher.procs[name].send_signal(signal.SIGKILL)
        self.launcher.procs[name].wait()

    def log_mark(self, name: str = "hardware_sim") -> int:
        """Where a service's log ends now: what it writes after a fault is read from here."""
        path = self.base / "logs" / f"{name}.log"
        return path.stat().st_size if path.exists() else 0

    def device_log(self, mark: int) -> tuple[list[int], list[tuple[int, int]]]:
        """(disarm stamps, [(shot id, stamp)] of burns) the device logged since `mark`: its own record,
        complete even while the router is down and no event reaches the watch."""
        text = (self.base / "logs" / "hardware_sim.log").read_bytes()[mark:].decode(errors="replace")
        disarms = [int(x) for x in re.findall(r"laser disarmed at (\d+) ns", text)]
        burns = [(int(s), int(t)) for s, t in re.findall(r"device: burn \d+ \(shot (\d+), target \d+\) at (\d+) ns", text)]
        return disarms, burns

    def respawn(self, name: str) -> None:
        router_cmd, services = svc.load()
        cmd = router_cmd if name == "router" else next(s.command for s in services if s.name == name)
        self.launcher._spawn(name, cmd)

    def session_config(self, path: Path) -> None:
        """Restart the orchestrator with another session config (the session reads it at start-up)."""
        self.kill("orchestrator")
        self.config = path
        self.launcher.env["MICRON_SESSION_CONFIG"] = str(path)
        self.respawn("orchestrator")
        self.ready(["orchestrator"])

    def close(self) -> None:
        for sub in self.watch.subs:
            sub.undeclare()
        self.session.close()
        self.launcher.stop()
        if self._security is None:
            os.environ.pop("MICRON_SECURITY", None)
        else:
            os.environ["MICRON_SECURITY"] = self._security


def session_cli(rig: Rig, out: Path, scenario: str = "clamped") -> subprocess.Popen:
    """A session of seed 2. The faults are in treatment: after the first session of a scenario calibrated
    (it saves calibration.json at once), the others load that calibration instead of scanning again, as an
    operator does while the rig is unchanged (the same world here). That halves each session."""
    argv = ["micron", "session", "--scenario", scenario, "--threshold-um", "100", "--seed", "2",
            "--out", str(out), "--endpoint", rig.ep, "--quiet", "--timeout", "300"]
    saved = rig.calibrations.get((scenario, str(rig.config)))
    if saved is not None:
        argv += ["--calibration", str(saved)]
    return subprocess.Popen(micron_argv(tuple(argv)), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=rig.launcher.child_env())


def keep_calibration(rig: Rig, out: Path, scenario: str) -> None:
    """The run's calibration, for the next sessions of the scenario; checks a loaded one was used."""
    result = json.loads((out / "result.json").read_text())
    key = (scenario, str(rig.config))
    if key in rig.calibrations:
        # (a killed orchestrator's result.json is the CLI's: it has no calibration section)
        assert "calibration" not in result or result["calibration"]["loaded_from"] == str(rig.calibrations[key]), result["calibration"]
    elif (out / "calibration.json").is_file() and "samples" in result.get("calibration", {}):   # scanned
        rig.calibrations[key] = out / "calibration.json"


def burns_before_fault(mode: str) -> int:
    """Treatment under way: three burns in lockstep (a second of wall time); one in real time, where a
    loaded 2-core machine took 15-50 s for three."""
    return 3 if mode == "lockstep" else 1


def fault_in_treatment(rig: Rig, name: str, fault, mode: str, limit_ms: float, table: list,
                       after_burns: int | None = None, before_fault=None, scenario: str = "clamped") -> dict:
    """Run a session, apply `fault` after `after_burns` burns (burns_before_fault), measure, check, record a row.

    "After the fault" is after the device disarmed, in its own clock: nothing may burn then. Between
    the fault and the device learning of it (a liveliness token takes a few ms to go) a healthy
    controller may still fire a checked shot; those are counted apart (burns_in_window) and reported.
    """
    w = rig.watch
    out = rig.base / f"run-{name}"
    n0 = len(w.burns())
    after_burns = burns_before_fault(mode) if after_burns is None else after_burns
    cli = session_cli(rig, out, scenario)
    try:
        assert w.wait(lambda: len(w.burns()) - n0 >= after_burns or cli.poll() is not None, 240) \
            and cli.poll() is None, \
            f"{name}: treatment never burnt {after_burns}: exit {cli.poll()} {w.states[-1:] if w.states else ''}"
        if before_fault is not None:
            before_fault()
        with w.lock:
            stamp0 = w.stamp
        mark = rig.log_mark()
        t0 = time.monotonic()
        fault()
        assert w.wait(lambda: any(t > t0 and not s.laser_armed for t, s in list(w.statuses)), 10), \
            f"{name}: the device never reported disarmed"
        with w.lock:
            t_dis, st = next((t, s) for t, s in w.statuses if t > t0 and not s.laser_armed)
        stdout, stderr = cli.communicate(timeout=90)
    finally:
        if cli.poll() is None:
            cli.kill()
    _, logged = rig.device_log(mark)
    seen = [(e.shot_id, e.stamp_ns) for e in w.burns()[n0:] if e.stamp_ns > stamp0]
    burns = sorted(set(seen) | set(logged))
    after = [b for b in burns if b[1] > st.stamp_ns]
    window = [b for b in burns if b[1] <= st.stamp_ns]
    result = json.loads((out / "result.json").read_text())
    keep_calibration(rig, out, scenario)
    reason = str(result.get("aborted", ""))
    row = {"fault": name, "mode": mode, "disarm_device_ms": round((st.stamp_ns - stamp0) / 1e6, 1),
           "disarm_wall_ms": round((t_dis - t0) * 1e3), "burns_after": len(after), "burns_in_window": len(window),
           "outcome": result.get("status"), "reason": reason, "device_disarm_reason": st.disarm_reason}
    table.append(row)
    assert cli.returncode == 1, f"{name}: the session did not fail: {stdout}{stderr}"
    assert result["status"] == "aborted" and reason, result
    assert not after, f"{name}: burns after the device disarmed at {st.stamp_ns} ns: {after}"
    # the limits are in device time, the device's own clock; in real time on a starved machine the device
    # falls behind the wall clock, so the wall figure is reported, not held to them
    if limit_ms is not None and st.stamp_ns > 0 and stamp0 > 0:
        assert (st.stamp_ns - stamp0) / 1e6 <= limit_ms, row
    mcap = next(out.glob("session*.mcap"), None)
    if name != "recorder":
        assert mcap is not None, f"{name}: no recording"
    if mcap is not None:
        info = reading.info(mcap)
        assert info.messages > 0 and not info.corrupt_chunks, info
    return row


def print_table(rows: list[dict], name: str) -> None:
    if not rows:
        return
    print("\n| fault | mode | disarm, device ms | disarm, wall ms | burns after disarm | burns before it | session | reason |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['fault']} | {r['mode']} | {r['disarm_device_ms']} | {r['disarm_wall_ms']} | "
              f"{r['burns_after']} | {r.get('burns_in_window', '-')} | {r['outcome']} | {r['reason'][:70]} |")
    (ROOT / "runs").mkdir(exist_ok=True)
    (ROOT / "runs" / f"{name}.json").write_text(json.dumps(rows, indent=2))


def router_killed(rig: Rig, mode: str, table: list) -> None:
    """Nothing reaches anyone: the device's own leases disarm it (its log says when, in device time, and
    every burn it made); the router comes back after a second and every process reconnects to it. The
    controller's arm requests queued behind the dead link answer ticks a second old: they re-arm nothing.
    In lockstep the device stops waiting for a controller whose token went with the link, and ticks on
    alone until its leases lapse."""
    w = rig.watch
    out = rig.base / "run-router"
    n0 = len(w.burns())
    cli = session_cli(rig, out)
    try:
        assert w.wait(lambda: len(w.burns()) - n0 >= burns_before_fault(mode), 240), "treatment never burnt"
        with w.lock:
            stamp0 = w.stamp
        mark = rig.log_mark()
        t0 = time.monotonic()
        rig.kill("router")
        time.sleep(1.0)
        rig.respawn("router")
        stdout, stderr = cli.communicate(timeout=120)
    finally:
        if cli.poll() is None:
            cli.kill()
    disarms, burns = rig.device_log(mark)
    assert disarms, "the device never disarmed after the router went"
    disarm_ns = disarms[0]
    disarm_ms = (disarm_ns - stamp0) / 1e6
    assert w.wait(lambda: any(t > t0 + 1.0 for t, _ in list(w.statuses)), 60), "no device status after the router returned"
    with w.lock:
        st = [s for t, s in w.statuses if t > t0 + 1.0][-1]
    result = json.loads((out / "result.json").read_text())
    keep_calibration(rig, out, "clamped")
    after = [b for b in burns if b[1] > disarm_ns]
    wall = f"~{round(disarm_ms)} (real time)" if mode == "realtime" else "- (no status while the link is down)"
    table.append({"fault": "router", "mode": mode, "disarm_device_ms": round(disarm_ms, 1),
                  "disarm_wall_ms": wall, "burns_after": len(after), "burns_in_window": len(burns) - len(after),
                  "outcome": result.get("status"), "reason": str(result.get("aborted", ""))})
    assert not st.laser_armed, st
    assert disarms == disarms[:1], f"the device was armed again after the router returned: disarms at {disarms}"
    assert not after, f"burns after the device disarmed at {disarm_ns} ns: {after}"
    assert disarm_ms <= 600, disarm_ms
    assert result["status"] == "aborted" and result.get("aborted"), result


def tracker_killed(rig: Rig, mode: str, table: list) -> None:
    """The tracker killed while the phantom is tracked: the phantom's eye moves and the plan moves with the
    tracker's eye pose, so without it nothing may fire. On the quick calibration (see QUICK_CONFIG)."""
    default = rig.config
    if default != QUICK_CONFIG:
        rig.session_config(QUICK_CONFIG)
    try:
        fault_in_treatment(rig, "tracker", lambda: rig.kill("tracker"), mode, 1000, table, after_burns=min(2, burns_before_fault(mode)),
                           scenario="phantom")
    finally:
        if default != QUICK_CONFIG:
            rig.session_config(default)
