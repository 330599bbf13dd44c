"""The permissions come from the graph alone, deny by default, and hold the rig's rules."""
from __future__ import annotations

import dataclasses
import stat

import pytest

from protocol import graph as G
from protocol import acl
from services.security import credentials


def test_access_control_is_default_deny_and_per_identity():
    a = acl.access_control("micron/rig0", tls=True)
    assert a["enabled"] and a["default_permission"] == "deny"
    assert {s["id"] for s in a["subjects"]} == set(credentials.IDENTITIES)
    assert all(s["cert_common_names"] == s["usernames"] == [s["id"]] for s in a["subjects"])
    rules = {r["id"]: r for r in a["rules"]}
    puts = {p["id"]: [k for rid in p["rules"] if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == ["ingress"]
                      for k in rules[rid]["key_exprs"]] for p in a["policies"]}
    assert "micron/rig0/device/cmd/laser" in puts["controller"]
    for ident in ("monitor", "foxglove", "recorder", "web", "cli", "vision", "orchestrator"):
        assert "micron/rig0/device/cmd/laser" not in puts[ident]
    assert puts["monitor"] == [] and sorted(puts["recorder"]) == ["micron/rig0/recorder/heartbeat",
                                                                   "micron/rig0/recorder/status"]


@pytest.mark.parametrize("who,kind,key,words", [
    ("web", "publishes", "device/cmd/laser", "web publishes device/cmd/laser"),
    ("vision", "publishes", "sim/truth/burn", "vision publishes sim/truth/**"),
    ("controller", "subscribes", "sim/truth/**", "controller subscribes to sim/truth/**"),
    ("recorder", "subscribes", "**", "recorder subscribes to sim/truth/**"),   # truth is scoring's alone
    ("monitor", "publishes", "session/cmd", "monitor publishes session/cmd"),
    ("orchestrator", "publishes", "device/cmd/laser", "orchestrator publishes device/cmd/laser"),
])
def test_a_graph_that_breaks_the_rules_is_refused(who, kind, key, words):
    g = G.load_graph()

    def widen(d):
        return dataclasses.replace(d, **{kind: getattr(d, kind) + (key,)}) if acl.identity_of(d.name) == who else d

    bad = G.Graph(g.router_command, tuple(map(widen, g.services)), tuple(map(widen, g.clients)))
    with pytest.raises(acl.PolicyError, match=words.replace("*", r"\*")):
        acl.access_control("micron/rig0", tls=False, graph=bad)


def test_credentials_are_owner_only_and_made_once(tmp_path):
    folder = credentials.ensure(tmp_path / "state")
    assert credentials.ensure(tmp_path / "state") == folder
    first = credentials.identity("device", folder).password()
    for p in [folder, *folder.rglob("*")]:
        assert stat.S_IMODE(p.stat().st_mode) & 0o077 == 0, p
    assert credentials.identity("device", folder).password() == first
    assert credentials.identity("vision", folder).password() != first
    # each identity's folder has its own key and nothing of another's
    assert sorted(p.name for p in (folder / "identities" / "monitor").iterdir()) == \
        ["ca.pem", "cert.pem", "key.pem", "password"]
    with pytest.raises(credentials.CredentialError, match="identity 'nobody'"):
        credentials.identity("nobody", folder)


def test_nothing_secret_is_committed():
    import subprocess
    from tests.conftest import ROOT
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert not [f for f in files if f.startswith(".micron/") or f.endswith(("key.pem", "usrpwd.txt"))]
    assert ".micron/" in (ROOT / ".gitignore").read_text()


def test_the_refusal_count_reads_zenohs_decisions_and_skips_the_declaration_burst():
    from services.security.router_log import RefusalTap
    t = RefusalTap()
    pre = "2026-12-16T14:36:11Z TRACE rx-0 zenoh::net::routing::interceptor::access_control: "
    z = "5afb2a3ebe390dbe09ff8beea7605cc5"
    subj = f"{z} on Interface(lo)+Username(monitor)+Transport(Tcp)+{z}"
    lines = [  # a declaration: every kind decided at once, no message
        f"{subj} is unauthorized to Query (ingress) on micron/rig0/device/cmd/laser",
        f"{subj} is unauthorized to Reply (ingress) on micron/rig0/device/cmd/laser",
        f"{subj} is unauthorized to Put (ingress) on micron/rig0/device/cmd/laser",
        f"{subj} is unauthorized to Delete (ingress) on micron/rig0/device/cmd/laser",
        # then two puts on that key, one on a key never declared, an authorised one and an egress refusal
        f"Using cached result: {z} is unauthorized to Put (ingress) on micron/rig0/device/cmd/laser",
        f"Using cached result: {z} is unauthorized to Put (ingress) on micron/rig0/device/cmd/laser",
        f"{subj} is unauthorized to Put (ingress) on micron/rig0/session/cmd",
        f"Using cached result: {z} is authorized to Put (ingress) on micron/rig0/monitor/status",
        f"Using cached result: {z} is unauthorized to Put (egress) on micron/rig0/sim/truth/burn",
    ]
    for ln in lines:
        assert t.feed_line((pre + ln).encode())
    assert not t.feed_line(b"2026 WARN zenoh::net::runtime: something else")   # passed on
    assert t.snapshot() == {"monitor put micron/rig0/device/cmd/laser": 2, "monitor put micron/rig0/session/cmd": 1}


def test_an_identity_added_later_gets_credentials_from_the_same_ca(tmp_path):
    import shutil
    folder = credentials.ensure(tmp_path / "state")
    shutil.rmtree(folder / "identities" / "ros2")
    lines = [ln for ln in (folder / "router" / "usrpwd.txt").read_text().splitlines() if not ln.startswith("ros2:")]
    (folder / "router" / "usrpwd.txt").write_text("\n".join(lines) + "\n")
    device_pw = credentials.identity("device", folder).password()
    credentials.ensure(folder)
    ros2 = credentials.identity("ros2", folder)
    assert f"ros2:{ros2.password()}" in (folder / "router" / "usrpwd.txt").read_text()
    assert credentials.identity("device", folder).password() == device_pw
    from cryptography import x509
    ca = x509.load_pem_x509_certificate((folder / "ca" / "ca.pem").read_bytes())
    cert = x509.load_pem_x509_certificate(ros2.cert.read_bytes())
    assert cert.issuer == ca.subject
    cert.verify_directly_issued_by(ca)
