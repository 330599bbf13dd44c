"""Faults injected into a live real-time rig (real processes, a real router): each ends disarmed,
with no burn after it, the session aborted with its reason, result.json written and the recording
readable. One rig serves every kill in turn (the killed process is started again before the next);
the router goes last. Run with `-s` to print the table: fault, time to disarm in device time and
wall, burns after, outcome (also written to runs/faults-realtime.json).
"""
from __future__ import annotations

import time

import pytest

from protocol import keys as K
from protocol import messages as m
from tests.faults.fault_helpers import Rig, fault_in_treatment, print_table, router_killed, tracker_killed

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
    tracker_killed(rt, "realtime", TABLE)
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
    # the arm-only shots judged before the permit is forged: the device judges each shot as it arrives,
    # but shots and the permit travel on different keys, which nothing orders end to end
    forged = lambda: [e for e in list(w.events[e0:]) if e.shot_id >= 10**9]
    assert w.wait(lambda: len(forged()) >= 5, 10), w.events[e0:]
    permit.put(m.SessionPermit(stamp_ns=stamp, grant_id=77, permitted=True, operator_enable=True,
                               reason="forged").encode())
    fire.put(m.LaserFire(stamp_ns=stamp, shot_id=10**9 + 10, target_id=0, beam_error_um=0.0).encode())
    # the forged shots' own events (a late refusal of the last session's shots may still arrive)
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
    router_killed(rt, "realtime", TABLE)
