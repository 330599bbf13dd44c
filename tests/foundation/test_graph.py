"""The graph (configs/services.yaml) is the one declaration of who exchanges which key: the code may
declare nothing it does not list, statically (every literal key in a service's declarations) and at
run time (the node skeleton refuses), and what is derived from it is current."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from protocol import graph
from protocol import keys as K
from protocol import messages as m
from tests.conftest import ROOT

# the node skeleton's declaring calls, and the graph list each one must be in
CALLS = {"subscribe": "subscribes", "subscribe_raw": "subscribes", "publish": "publishes", "send": "publishes",
         "queryable": "serves", "query": "queries", "liveliness_token": "liveliness",
         "watch_liveliness": "watches"}


def service_files(decl: graph.ServiceDecl) -> list[Path]:
    """The modules of a service: its entry's package (the orchestrator: its top-level modules)."""
    pkg = ROOT.joinpath(*decl.entry.split(":")[0].split(".")[:-1])
    return sorted(pkg.glob("*.py")) if pkg.name == "orchestrator" else sorted(pkg.rglob("*.py"))


def declared_literals(path: Path) -> list[tuple[str, str, int]]:
    """(call, key, line) of every declaring call whose key is a literal string."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in CALLS \
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            out.append((node.func.attr, node.args[0].value, node.lineno))
    return out


@pytest.mark.parametrize("decl", graph.services(), ids=lambda d: d.name)
def test_code_declares_only_what_the_graph_lists(decl):
    files = service_files(decl)
    assert files, f"{decl.name}: no modules under its entry {decl.entry}"
    found, undeclared = 0, []
    for path in files:
        text = path.read_text()
        # every declaration goes through the node skeleton, which checks the graph at run time too
        for raw in ("session.declare_subscriber", "session.declare_publisher", "session.declare_queryable",
                    "session.get(", "liveliness()"):
            if decl.external:        # its keys outside the namespace are its own to declare
                break
            assert raw not in text, f"{path.relative_to(ROOT)} declares with {raw} around services/node.py"
        for call, key, line in declared_literals(path):
            found += 1
            if not decl.allows(CALLS[call], key):
                undeclared.append(f"{path.relative_to(ROOT)}:{line} {call}({key!r})")
    calls = sum(f".{c}(" in p.read_text() for p in files for c in CALLS)
    assert found or calls, f"{decl.name}: no declarations found (does the scan still see its node?)"
    assert not undeclared, f"{decl.name} declares keys configs/services.yaml does not list: {undeclared}"


def test_every_graph_key_is_a_key_of_the_table():
    g = graph.load_graph()
    table = [s.rel for s in K.KEYS]
    for proc in g.services + g.clients:
        for kind in graph.KINDS:
            for key in getattr(proc, kind):
                assert any(graph.intersects(key, rel) for rel in table), \
                    f"{proc.name}.{kind}: {key!r} is no key of protocol/keys.py"


def test_every_published_key_has_a_writer_and_a_reader():
    g = graph.load_graph()
    for spec in K.KEYS:
        kinds = {"pub": ("publishes", "subscribes"), "query": ("queries", "serves"),
                 "liveliness": ("liveliness", "watches")}[spec.kind]
        writers = g.who(kinds[0], spec.rel, touching=True)
        readers = g.who(kinds[1], spec.rel)
        assert writers, f"{spec.rel}: nobody in the graph writes it"
        assert [r for r in readers if r != "recorder"], f"{spec.rel}: nobody but the recorder reads it"


def test_monitor_keys_are_in_the_graph():
    from services.monitor.model import KEYS
    g = graph.load_graph()
    for name in ("monitor", "web"):
        missing = [k for k in KEYS if not g.find(name).allows("subscribes", k)]
        assert not missing, f"{name} subscribes to {missing}, not in the graph"


def test_key_expressions():
    inc, meet = graph.includes, graph.intersects
    assert inc("**", "a/b") and inc("*/heartbeat", "vision/heartbeat") and inc("a/**", "a/*")
    assert not inc("*/heartbeat", "a/b/heartbeat") and not inc("lockstep/x", "lockstep/*") and not inc("a/*", "a/**")
    assert meet("lockstep/vision", "lockstep/*") and meet("**", "sim/truth/state") and not meet("device/*", "vision/x")


def test_malformed_graph_is_refused():
    base = {"router": {"command": ["micron", "router"]},
            "services": [{"name": "a", "entry": "x:y", "command": ["a"], "publishes": ["a/b"]}]}
    g = graph.parse(base)
    assert g.find("a").publishes == ("a/b", "a/heartbeat", "a/status")
    with pytest.raises(graph.GraphError, match="unknown fields"):
        graph.parse({**base, "services": [{"name": "a", "entry": "x:y", "command": ["a"], "publish": []}]})
    with pytest.raises(graph.GraphError, match="relative keys"):
        graph.parse({**base, "services": [{"name": "a", "entry": "x:y", "command": ["a"], "publishes": "a/b"}]})
    with pytest.raises(graph.GraphError, match="entry and a command"):
        graph.parse({**base, "services": [{"name": "a"}]})


class _FakeSession:
    """Records declarations; what Node needs of a zenoh session, without a router."""

    def __init__(self):
        self.declared: list[str] = []

    def declare_subscriber(self, key, cb, **kw):
        self.declared.append(key)
        return self

    declare_queryable = declare_subscriber

    def declare_publisher(self, key, **kw):
        self.declared.append(key)
        return self

    def put(self, payload):
        pass

    def liveliness(self):
        return self

    def declare_token(self, key):
        self.declared.append(key)
        return self

    def undeclare(self):
        pass

    def close(self):
        pass


def test_node_refuses_a_key_its_service_does_not_list(monkeypatch):
    from services import node as node_mod
    monkeypatch.setattr(node_mod.zconfig, "open_client", lambda connect=None, identity=None: _FakeSession())
    vision = node_mod.Node("vision")
    try:
        vision.subscribe("device/camera/left", lambda msg: None)           # listed: declared
        with pytest.raises(graph.GraphError, match="device/cmd/goal"):
            vision.subscribe("device/cmd/goal", lambda msg: None)
        with pytest.raises(graph.GraphError, match="device/cmd/laser"):
            vision.publish("device/cmd/laser", m.LaserFire(stamp_ns=1, shot_id=1, target_id=0, beam_error_um=0.0))
        with pytest.raises(graph.GraphError, match="lockstep/controller"):
            vision.liveliness_token("lockstep/controller")
        # its own liveliness token (every node holds one), then the one subscription allowed
        assert vision.session.declared == ["micron/rig0/alive/vision", "micron/rig0/device/camera/left"]
    finally:
        vision.close()
    probe = node_mod.Node("probe")          # not a service of the graph: unchecked
    try:
        probe.subscribe("device/cmd/goal", lambda msg: None)
    finally:
        probe.close()


def test_derived_files_are_current():
    from protocol import composegen, docgen
    assert docgen.main(["--check"]) == 0, "docs/protocol.md is stale: run python -m protocol.docgen"
    assert composegen.main(["--check"]) == 0, "docker-compose.yml is stale: run python -m protocol.composegen"
