"""Faults injected into a live real-time rig (real processes, a real router): each ends disarmed,
with no burn after it, the session aborted with its reason, result.json written and the recording
readable. One rig serves every kill in turn (the killed process is started again before the next);
the router goes last. Run with `-s` to print the table: fault, time to disarm in device time and
wall, burns after, outcome (also written to runs/faults-realtime.json).
"""
from __future__ import annotations

import json
import time

import pytest

from protocol import keys as K
from protocol import messages as m
from tests.faults.fault_helpers import FAULTS_CONFIG, QUICK_CONFIG, Rig, fault_in_treatment, print_table, session_cli

pytestmark = pytest.mark.slow
TABLE: list[dict] = []


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("faults-rt"), "realtime")
    yield rig
    rig.close()
    print_table(TABLE, "faults-realtime")


# ------------------------------------------------------------------ real time

def test_vision_killed_and_forged_late_duplicate_fires_refused(rt):
    w = rt.watch

    def forge():
        # a copy of the controller's last shot (duplicate) and one decided 100 ms ago (late)
        with w.lock:
            last = w.fires[-1]
            stamp = w.stamp
        pub = rt.session.declare_publisher(K.key("device/cmd/laser"))
        pub.put(m.LaserFire(stamp_ns=last.stamp_ns, shot_id=last.shot_id, target_id=last.target_id,
                            beam_error_um=0.0).encode())
        pub.put(m.LaserFire(stamp_ns=stamp - 100_000_000, shot_id=last.shot_id + 1, target_id=last.target_id + 1,
                            beam_error_um=0.0).encode())
        assert w.wait(lambda: sum(1 for e in list(w.events) if not e.fired and (
            "duplicate_shot" in e.refusals or "stale_shot" in e.refusals)) >= 2, 5), w.events[-5:]
        pub.undeclare()

    fault_in_treatment(rt, "vision", lambda: rt.kill("vision"), "realtime", 1000, TABLE, before_fault=forge)
    fired_shots = [e.shot_id for e in w.burns()]
    assert len(fired_shots) == len(set(fired_shots))       # no shot burnt twice
    rt.respawn("vision")
    rt.ready(["vision"])


def test_controller_killed(rt):
    fault_in_treatment(rt, "controller", lambda: rt.kill("controller"), "realtime", 200, TABLE)
    rt.respawn("controller")
    rt.ready(["controller"])


def test_tracker_killed_while_tracking(rt):
    # the phantom's eye moves and the plan moves with the tracker's eye pose: without it nothing may fire
    rt.session_config(QUICK_CONFIG)
    try:
        fault_in_treatment(rt, "tracker", lambda: rt.kill("tracker"), "realtime", 1000, TABLE, after_burns=2,
                           scenario="phantom")
    finally:
        rt.session_config(FAULTS_CONFIG)
    rt.respawn("tracker")
    rt.ready(["tracker"])


def test_recorder_killed(rt):
    fault_in_treatment(rt, "recorder", lambda: rt.kill("recorder"), "realtime", 1000, TABLE)
    rt.respawn("recorder")
    rt.ready(["recorder"])


def test_recorder_disk_full(rt):
    flag = rt.base / "disk-full"
    try:
        fault_in_treatment(rt, "recorder disk full", lambda: flag.write_text("full"), "realtime", 1000, TABLE)
    finally:
        flag.unlink(missing_ok=True)


def test_orchestrator_killed(rt):
    fault_in_treatment(rt, "orchestrator", lambda: rt.kill("orchestrator"), "realtime", 600, TABLE)
    rt.respawn("orchestrator")
    rt.ready(["orchestrator"])


def test_forged_arm_and_permit_alone_never_fire(rt):
    """No session: a client that arms, or permits, and fires gets refusals and no burn."""
    w = rt.watch
    n0, e0 = len(w.burns()), len(w.events)
    with w.lock:
        stamp = w.stamp
    arm = rt.session.declare_publisher(K.key("device/cmd/arm"))
    permit = rt.session.declare_publisher(K.key("device/cmd/permit"))
    fire = rt.session.declare_publisher(K.key("device/cmd/laser"))
    for i in range(5):
        arm.put(m.ArmRequest(stamp_ns=stamp, armed=True, program_id=1).encode())
        fire.put(m.LaserFire(stamp_ns=stamp, shot_id=10**9 + i, target_id=0, beam_error_um=0.0).encode())
        time.sleep(0.02)
    permit.put(m.SessionPermit(stamp_ns=stamp, grant_id=77, permitted=True, operator_enable=True,
                               reason="forged").encode())
    fire.put(m.LaserFire(stamp_ns=stamp, shot_id=10**9 + 10, target_id=0, beam_error_um=0.0).encode())
    # the forged shots' own events (a late refusal of the last session's shots may still arrive)
    forged = lambda: [e for e in list(w.events[e0:]) if e.shot_id >= 10**9]
    assert w.wait(lambda: len(forged()) >= 6, 10), w.events[e0:]
    refused = forged()
    assert all(not e.fired and e.refusals for e in refused), refused
    # the arm alone: the session's channel denies every shot
    arm_only = [e for e in refused if e.shot_id < 10**9 + 10]
    assert len(arm_only) == 5 and all("permit_denied" in e.refusals for e in arm_only), arm_only
    # arm and permit both forged: whether the arm's lease has lapsed by then depends on the machine's
    # speed; if it has not, the device's own check of the shot still refuses it (stale, no plan, a
    # burnt or missed target)
    last = [e for e in refused if e.shot_id == 10**9 + 10]
    assert last and set(last[0].refusals) & {"arm_not_requested", "stale_shot", "no_plan", "target_already_burnt",
                                             "beam_off_target", "target_not_in_plan"}, last
    assert len(w.burns()) == n0
    permit.put(m.SessionPermit(stamp_ns=stamp, grant_id=77, permitted=False, operator_enable=False,
                               reason="test over").encode())
    for p in (arm, permit, fire):
        p.undeclare()
    TABLE.append({"fault": "forged arm / permit / fire", "mode": "realtime", "disarm_device_ms": "-",
                  "disarm_wall_ms": "-", "burns_after": 0, "outcome": "refused",
                  "reason": ", ".join(sorted({r for e in refused for r in e.refusals}))})


def test_router_killed(rt):
    """Nothing reaches anyone: the device's own leases disarm it (its log says when, in device time, and
    every burn it made); the router comes back after a second and every process reconnects to it. The
    controller's arm requests queued behind the dead link answer ticks a second old: they re-arm nothing."""
    w = rt.watch
    out = rt.base / "run-router"
    n0 = len(w.burns())
    cli = session_cli(rt, out)
    try:
        assert w.wait(lambda: len(w.burns()) - n0 >= 3, 240), "treatment never burnt 3"
        with w.lock:
            stamp0 = w.stamp
        mark = rt.log_mark()
        t0 = time.monotonic()
        rt.kill("router")
        time.sleep(1.0)
        rt.respawn("router")
        stdout, stderr = cli.communicate(timeout=120)
    finally:
        if cli.poll() is None:
            cli.kill()
    disarms, burns = rt.device_log(mark)
    assert disarms, "the device never disarmed after the router went"
    disarm_ns = disarms[0]
    disarm_ms = (disarm_ns - stamp0) / 1e6
    assert w.wait(lambda: any(t > t0 + 1.0 for t, _ in list(w.statuses)), 60), "no device status after the router returned"
    with w.lock:
        st = [s for t, s in w.statuses if t > t0 + 1.0][-1]
    result = json.loads((out / "result.json").read_text())
    after = [b for b in burns if b[1] > disarm_ns]
    TABLE.append({"fault": "router", "mode": "realtime", "disarm_device_ms": round(disarm_ms, 1),
                  "disarm_wall_ms": f"~{round(disarm_ms)} (real time)", "burns_after": len(after),
                  "burns_in_window": len(burns) - len(after),
                  "outcome": result.get("status"), "reason": str(result.get("aborted", ""))})
    assert not st.laser_armed, st
    assert disarms == disarms[:1], f"the device was armed again after the router returned: disarms at {disarms}"
    assert not after, f"burns after the device disarmed at {disarm_ns} ns: {after}"
    assert disarm_ms <= 600, disarm_ms
    assert result["status"] == "aborted" and result.get("aborted"), result
