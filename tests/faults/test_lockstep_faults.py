"""Faults in a lockstep (accelerated) rig: vision, orchestrator, recorder and controller killed
mid-treatment, the tracker killed while the phantom is tracked, the router killed (last), and the empty
`hold` program (refused at decode; the rig keeps ticking). Table in runs/faults-lockstep.json."""
from __future__ import annotations

import numpy as np
import pytest

from protocol import keys as K
from protocol import messages as m
from tests.faults.fault_helpers import Rig, fault_in_treatment, print_table, router_killed, tracker_killed

pytestmark = pytest.mark.slow
TABLE: list[dict] = []


@pytest.fixture(scope="module")
def ls(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("faults-ls"), "accelerated")
    yield rig
    rig.close()
    print_table(TABLE, "faults-lockstep")


def test_empty_hold_is_refused_and_the_lockstep_rig_keeps_ticking(ls):
    w = ls.watch
    bad = m.ControllerProgram(program_id=9001, kind="hold", waypoints=[], targets_mm=np.zeros((0, 3)),
                              target_ids=np.zeros(0, np.int64), threshold_um=0.0, d_lim_mm=3.0, rcm_mm=np.zeros(3),
                              mode="automated", rate_hz=0.0, zones=[], tracking=False, calibration_id=-1,
                              surface_id=-1, operator_enable=False)
    ls.session.put(K.key("controller/cmd"), bad.encode())        # encode() does not validate: a raw sender
    assert w.wait(lambda: w.rejected.get(K.key("controller/cmd"), 0) >= 1, 10), w.rejected
    with w.lock:
        before = w.stamp
    tip = np.array([0.0, 0.0, 0.0])
    good = m.ControllerProgram(**{**bad.__dict__, "program_id": 9002,
                                  "waypoints": [m.Waypoint(t_s=0.0, tip_mm=tip, rcm_mm=tip + [0, 0, -17.0])]})
    ls.session.put(K.key("controller/cmd"), good.encode())
    assert w.wait(lambda: w.stamp > before + 50_000_000, 30), (before, w.stamp)   # ticking again
    ls.session.put(K.key("controller/cmd"), m.ControllerProgram(**{**bad.__dict__, "program_id": 9003,
                                                                   "kind": "stop"}).encode())
    TABLE.append({"fault": "empty hold program", "mode": "lockstep", "disarm_device_ms": "-", "disarm_wall_ms": "-",
                  "burns_after": 0, "outcome": "refused at decode, rig ticks",
                  "reason": f"controller/cmd rejected {w.rejected.get(K.key('controller/cmd'))}x"})


@pytest.mark.parametrize("name", ["vision", "orchestrator", "recorder"])
def test_killed_in_lockstep(ls, name):
    fault_in_treatment(ls, name, lambda: ls.kill(name), "lockstep", 1000, TABLE)
    ls.respawn(name)
    ls.ready([name])


def test_controller_killed_in_lockstep(ls):
    fault_in_treatment(ls, "controller", lambda: ls.kill("controller"), "lockstep", 200, TABLE)
    ls.respawn("controller")
    ls.ready(["controller"])


def test_tracker_killed_while_tracking_in_lockstep(ls):
    tracker_killed(ls, "lockstep", TABLE)


def test_router_killed_in_lockstep(ls):
    router_killed(ls, "lockstep", TABLE)
