"""docker-compose.yml validates with a real compose implementation and mirrors the launcher's list."""
from __future__ import annotations

import shutil
import subprocess

import pytest
import yaml

from protocol import graph as svc
from tests.conftest import ROOT


def compose_config() -> dict:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.fail("docker-compose is not installed: `sudo apt-get install docker-compose` (Debian's package; "
                    "`make test` as root installs it)", pytrace=False)
    out = subprocess.run([exe, "-f", str(ROOT / "docker-compose.yml"), "config"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return yaml.safe_load(out.stdout)


def test_compose_is_generated_from_the_graph():
    from protocol import composegen
    assert (ROOT / "docker-compose.yml").read_text() == composegen.render(), \
        "docker-compose.yml is stale: run python -m protocol.composegen"


def test_compose_validates_and_matches_launcher():
    conf = compose_config()
    _, services = svc.load()
    compose_services = {k: v for k, v in conf["services"].items() if k != "router"}
    assert list(compose_services) == sorted(s.name for s in services) or \
        set(compose_services) == {s.name for s in services}
    for s in services:
        c = compose_services[s.name]
        assert tuple(c["command"]) == s.command, f"{s.name}: compose runs {c['command']}, launcher {s.command}"
        assert c["environment"]["MICRON_ZENOH_CONNECT"] == "tls/router:7447"   # mutual TLS in compose
        assert c["environment"]["MICRON_CREDENTIALS"] == "/run/secrets"
        ident = "device" if s.name == "hardware_sim" else s.name
        assert {x["source"] for x in c["secrets"]} >= {f"{ident}_cert", f"{ident}_key", f"{ident}_password"}
        assert all(x["source"].startswith(ident + "_") for x in c["secrets"]), "only its own identity's secrets"
        assert c["build"]["context"] == str(ROOT)
        # an optional service starts only with its profile, as `micron up` starts it only when asked
        assert (c.get("profiles") == [s.name]) == s.optional, f"{s.name}: profiles {c.get('profiles')}"
    router = conf["services"]["router"]
    assert router["command"][:2] == ["micron", "router"] and router["command"][-1].startswith("tls/")
    # published on the host's loopback only (MICRON_ROUTER_BIND opens it; the router is mTLS either way)
    assert [p for p in router["ports"] if "7447" in str(p)], router["ports"]
    assert all(str(p.get("host_ip", "127.0.0.1") if isinstance(p, dict) else p).startswith("127.0.0.1")
               for p in router["ports"]), router["ports"]


def test_client_config_is_client_mode_without_scouting(without_acl):
    from services import zconfig
    import json
    conf = zconfig.client_config("tcp/127.0.0.1:1")
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
