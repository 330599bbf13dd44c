"""The monitors' smaller parts: the page's commands, the bridge's channel list, a busy port."""
from __future__ import annotations

import socket

import pytest

from protocol import keys as K
from protocol import messages as m
from services.foxglove.bridge import relayed_keys
from services.web.app import Hub, create_app, scenarios, session_command
from services.web.node import HttpServer


def test_page_commands_become_session_commands(tmp_path):
    pattern = tmp_path / "t.json"
    pattern.write_text('{"targets_mm": [[0, 0]]}')
    cmd = session_command({"command": "start", "scenario": "clamped", "threshold_um": "50", "seed": 3,
                           "pattern": str(pattern)}, tmp_path / "runs")
    assert (cmd.command, cmd.scenario, cmd.threshold_um, cmd.seed, cmd.pattern) == \
        ("start", "clamped", 50.0, 3, str(pattern.resolve()))
    assert cmd.out_dir.startswith(str((tmp_path / "runs").resolve())) and cmd.out_dir.endswith("-web")
    m.SessionCommand.from_wire(cmd.to_wire())   # what the orchestrator will accept
    abort = session_command({"command": "abort"}, tmp_path, current_out_dir="/runs/a")
    assert abort.command == "abort" and abort.out_dir == "/runs/a"
    assert "clamped" in scenarios() and "base" not in scenarios()
    for bad, why in (({"command": "fire"}, "command"), ({"command": "start", "scenario": "mars"}, "scenario"),
                     ({"command": "start", "threshold_um": "nan"}, "finite number"),
                     ({"command": "start", "seed": "x"}, "integer"),
                     ({"command": "start", "pattern": str(tmp_path / "none.json")}, "not found")):
        with pytest.raises(ValueError, match=why):
            session_command(bad, tmp_path)


def test_bridge_offers_every_published_key_but_truth():
    keys = dict(relayed_keys(["vision", "web"]))
    assert keys["device/camera/left"] is m.CameraFrame and keys["web/heartbeat"] is m.Heartbeat
    assert keys["vision/status"] is m.ServiceStatus and keys["device/status"] is m.DeviceStatus
    assert not [k for k in keys if K.is_truth(k) or "*" in k or k.startswith("lockstep") or k == "vision/rpc"]


def test_a_busy_port_is_reported_not_fatal():
    hub = Hub(snapshot=dict, command=dict)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        busy = HttpServer(create_app(hub), "127.0.0.1", port)
        assert not busy.try_start() and str(port) in busy.error
    free = HttpServer(create_app(hub), "127.0.0.1", 0)
    assert free.try_start() and free.port > 0
    free.stop()
    assert not free.thread.is_alive()


def test_the_example_needs_nothing_from_this_project():
    import ast
    import sys
    from tests.conftest import ROOT
    tree = ast.parse((ROOT / "examples" / "monitor.py").read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert names - set(sys.stdlib_module_names) == {"zenoh", "msgpack"}, names
