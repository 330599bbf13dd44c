"""Simulator truth travels only on sim/truth/**, and no service but scoring reads it (not even the
recorder: scoring keeps what it read in the run folder's truth.mcap)."""
from __future__ import annotations

import re
import time

import pytest
import zenoh

from protocol import graph as svc
from services import zconfig
from services.node import Node
from tests.conftest import ROOT, service_logs

ALLOWED = {"scoring"}   # scoring is what truth is for


def test_no_service_code_names_truth_outside_the_allowed():
    offenders = []
    for path in list((ROOT / "services").rglob("*.py")) + list((ROOT / "orchestrator").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        # orchestrator/bench/ is the simulator's bench floor (benches, truth checks), never a service;
        # services/security/ holds the rule that forbids it
        if rel.startswith(("services/scoring/", "orchestrator/bench/", "services/security/")):
            continue
        text = path.read_text()
        if re.search(r"sim/truth|allow_truth\s*=\s*True", text):
            offenders.append(rel)
    # the device node publishes truth (the simulator's output); it never subscribes to it
    assert not offenders, offenders


def test_node_refuses_to_subscribe_to_truth(endpoint, launch):
    launch(only=[])  # just the router
    node = Node("probe")
    try:
        for rel in ("sim/truth/state", "sim/truth/burn", "sim/**", "**", "*/truth/*", "sim/*/burn"):
            with pytest.raises(PermissionError):
                node.subscribe(rel, lambda msg: None)
            with pytest.raises(PermissionError):   # raw, as the recorder and the bridges subscribe
                node.subscribe_raw(rel, lambda sample: None)
        node.subscribe_raw("sim/cmd/**", lambda sample: None)   # the rest of sim/ is not truth
    finally:
        node.close()


def test_the_recorder_hears_every_key_but_truth():
    """Its graph entry meets no truth key and covers every other key the rig has (a new key prefix
    would otherwise go unrecorded)."""
    from protocol import keys as K
    from protocol.graph import includes, intersects
    g = svc.load_graph()
    subs = svc.find("recorder").subscribes
    keys = {s.rel for s in K.KEYS if s.kind == "pub"} | {k for p in g.services + g.clients for k in p.publishes
                                                       if k != "**"} | {"router/status", "router/heartbeat"}
    truth = sorted(k for k in keys if intersects(k, "sim/truth/**"))
    assert truth, "no truth key found: the check would prove nothing"
    assert not [(k, e) for k in truth for e in subs if intersects(e, k)]
    assert not [k for k in sorted(keys) if k not in truth and not any(includes(e, k) for e in subs)]


def test_no_running_service_matches_a_truth_key(endpoint, launch, tmp_path):
    _, services = svc.load()
    names = [s.name for s in services if s.name not in ALLOWED]
    la = launch(only=names)
    from orchestrator.cli.watch import wait_for_services
    beats = wait_for_services(names, endpoint, timeout_s=90)   # ten processes on a shared machine
    assert set(names) <= set(beats), f"not alive: {set(names) - set(beats)}\n{service_logs(tmp_path)}"
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        pubs = [s.declare_publisher(f"micron/rig0/sim/truth/{k}") for k in ("state", "burn", "postop")]
        control = s.declare_publisher("micron/rig0/device/asap/pose")  # which services do read
        time.sleep(1.0)
        assert control.matching_status.matching, "the check cannot see subscribers at all"
        for p in pubs:
            assert not p.matching_status.matching, f"some service subscribes to {p.key_expr}"
    assert not la.dead(), la.dead()
