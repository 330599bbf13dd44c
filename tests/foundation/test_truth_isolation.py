"""Simulator truth travels only on sim/truth/**, and no service but the recorder and scoring reads it."""
from __future__ import annotations

import re
import time

import pytest
import zenoh

from protocol import graph as svc
from services import zconfig
from services.node import Node
from tests.conftest import ROOT, service_logs

ALLOWED = {"recorder", "scoring"}   # the recorder records every key; scoring is what truth is for


def test_no_service_code_names_truth_outside_the_allowed():
    offenders = []
    for path in list((ROOT / "services").rglob("*.py")) + list((ROOT / "orchestrator").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        # orchestrator/bench/ is the simulator's bench floor (benches, truth checks), never a service;
        # services/security/ holds the rule that forbids it
        if rel.startswith(("services/scoring/", "services/recorder/", "orchestrator/bench/", "services/security/")):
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
        for rel in ("sim/truth/state", "sim/truth/burn", "sim/**"):
            with pytest.raises(PermissionError):
                node.subscribe(rel, lambda msg: None)
    finally:
        node.close()


def test_no_running_service_matches_a_truth_key(endpoint, launch, tmp_path):
    _, services = svc.load()
    names = [s.name for s in services if s.name not in ALLOWED]
    la = launch(only=names)
    from orchestrator.cli.watch import wait_for_services
    beats = wait_for_services(names, endpoint, timeout_s=45)
    assert set(names) <= set(beats), f"not alive: {set(names) - set(beats)}\n{service_logs(tmp_path)}"
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        pubs = [s.declare_publisher(f"micron/rig0/sim/truth/{k}") for k in ("state", "burn", "postop")]
        control = s.declare_publisher("micron/rig0/device/asap/pose")  # which services do read
        time.sleep(1.0)
        assert control.matching_status.matching, "the check cannot see subscribers at all"
        for p in pubs:
            assert not p.matching_status.matching, f"some service subscribes to {p.key_expr}"
    assert not la.dead(), la.dead()
