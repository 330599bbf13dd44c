"""Identities, the router's access control and TLS, through a real router and real processes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

import protocol
from orchestrator.cli.launcher import Launcher, free_port
from orchestrator.cli.status import router_refusals
from orchestrator.cli.watch import wait_for_services
from protocol import messages as m
from services import zconfig
from services.security import credentials
from tests.conftest import ROOT, service_logs

NS = "micron/rig0"


class Inbox:
    """A subscriber as `identity` that keeps what arrives, by key."""

    def __init__(self, endpoint: str, identity: str, *keys: str):
        self.got: dict[str, list[bytes]] = {k: [] for k in keys}
        self.session = zconfig.open_client(endpoint, identity)
        self.subs = [self.session.declare_subscriber(f"{NS}/{k}", self._on(k)) for k in keys]

    def _on(self, k):
        return lambda s: self.got[k].append(s.payload.to_bytes())

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def settle(s: float = 0.6) -> None:
    time.sleep(s)   # declarations reach the router and back


def wait_for(cond, timeout_s: float = 8.0) -> bool:
    """Positive checks poll (a loaded machine delays delivery); negative ones wait a fixed time."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.05)
    return cond()


def arm() -> bytes:
    return m.ArmRequest(stamp_ns=1, armed=True, program_id=1).encode()


def permit() -> bytes:
    return m.SessionPermit(stamp_ns=1, grant_id=1, permitted=True, operator_enable=True, reason="forged").encode()


def fire(shot: int = 1) -> bytes:
    return m.LaserFire(stamp_ns=1, shot_id=shot, target_id=0, beam_error_um=1.0).encode()


def command(what: str) -> bytes:
    return m.SessionCommand(command=what, scenario="", threshold_um=0.0, rate_hz=0.0, seed=0, pattern="",
                            out_dir="", request_id=1, until="").encode()


def test_no_credentials_and_a_wrong_password_are_refused(endpoint, launch, tmp_path):
    launch(only=[])
    bare = zenoh.Config()   # a plain zenoh client, nothing of the project's
    bare.insert_json5("mode", '"client"')
    bare.insert_json5("connect/endpoints", json.dumps([endpoint]))
    bare.insert_json5("scouting/multicast/enabled", "false")
    with pytest.raises(zenoh.ZError):
        zenoh.open(bare)
    bare.insert_json5("transport/auth/usrpwd", json.dumps({"user": "device", "password": "guess"}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(bare)
    # the project's client says who was refused and what to do, in one line
    other = tmp_path / "other-state"
    credentials.ensure(other)
    env = dict(os.environ, MICRON_STATE_DIR=str(other))
    out = subprocess.run([sys.executable, "-m", "orchestrator.cli", "service", "controller"], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert "identity 'controller'" in last and "refused its credentials" in last and "MICRON_STATE_DIR" in last, out.stderr
    with pytest.raises(zconfig.CredentialError, match=r"identity 'controller': no credentials .*micron up"):
        credentials.identity("controller", tmp_path / "empty")


def test_the_monitors_commands_are_dropped_while_its_subscriptions_work(endpoint, launch, tmp_path, capsys):
    la = launch(only=["hardware_sim"], env={"MICRON_CLOCK": "realtime"})
    assert "hardware_sim" in wait_for_services(["hardware_sim"], endpoint, timeout_s=45), service_logs(tmp_path)
    device_in = Inbox(endpoint, "device", "device/cmd/arm", "device/cmd/permit", "device/cmd/laser")   # the device's view
    orch_in = Inbox(endpoint, "orchestrator", "session/cmd")
    burns = Inbox(endpoint, "scoring", "sim/truth/burn")
    events = Inbox(endpoint, "controller", "device/laser/event")
    monitor_sees = Inbox(endpoint, "monitor", "device/status", "session/state")
    monitor = zconfig.open_client(endpoint, "monitor")
    controller = zconfig.open_client(endpoint, "controller")
    orchestrator = zconfig.open_client(endpoint, "orchestrator")
    cli = zconfig.open_client(endpoint, "cli")
    try:
        settle()
        for _ in range(5):
            monitor.put(f"{NS}/device/cmd/arm", arm())          # the controller's arming channel
            monitor.put(f"{NS}/device/cmd/permit", permit())    # the session's
            monitor.put(f"{NS}/device/cmd/laser", fire())
            monitor.put(f"{NS}/session/cmd", command("start"))
            time.sleep(0.05)
        settle(1.0)
        assert device_in.got == {"device/cmd/arm": [], "device/cmd/permit": [], "device/cmd/laser": []}
        assert orch_in.got["session/cmd"] == []
        assert burns.got["sim/truth/burn"] == [] and events.got["device/laser/event"] == []
        # the same keys from the identities that own them do arrive: the check can fail
        controller.put(f"{NS}/device/cmd/laser", fire())
        controller.put(f"{NS}/device/cmd/arm", arm())
        orchestrator.put(f"{NS}/device/cmd/permit", permit())
        orchestrator.put(f"{NS}/session/state", b"state")
        cli.put(f"{NS}/session/cmd", command("abort"))
        assert wait_for(lambda: device_in.got["device/cmd/laser"] and device_in.got["device/cmd/permit"]
                        and device_in.got["device/cmd/arm"]
                        and orch_in.got["session/cmd"] and monitor_sees.got["session/state"]
                        and monitor_sees.got["device/status"]), (device_in.got.keys(), orch_in.got, monitor_sees.got.keys())
        assert [len(device_in.got[k]) for k in ("device/cmd/arm", "device/cmd/permit", "device/cmd/laser")] == [1, 1, 1]
        assert len(orch_in.got["session/cmd"]) == 1
        assert monitor_sees.got["session/state"] == [b"state"]
        refused = router_refusals(endpoint, 3.0)
        assert refused is not None
        for k in ("device/cmd/arm", "device/cmd/permit", "device/cmd/laser", "session/cmd"):
            assert refused.get(f"monitor put {NS}/{k}", 0) >= 5, refused
        from orchestrator.cli.app import main as micron
        assert micron(["status", "--endpoint", endpoint]) == 0
        assert f"monitor put {NS}/device/cmd/laser" in capsys.readouterr().out
    finally:
        for x in (device_in, orch_in, burns, events, monitor_sees):
            x.close()
        for s in (monitor, controller, orchestrator, cli):
            s.close()
    assert not la.dead(), (la.dead(), service_logs(tmp_path))


def test_forged_truth_never_reaches_scoring(endpoint, launch):
    launch(only=[])
    scoring = Inbox(endpoint, "scoring", "sim/truth/state", "sim/truth/burn")
    burn = m.SimBurn(stamp_ns=1, burn_id=0, target_id=0, center_mm=np.zeros(3), center_eye_mm=np.zeros(3),
                     normal_eye=np.array([0.0, 0.0, 1.0])).encode()
    try:
        settle()
        for ident in ("vision", "controller", "monitor"):
            with zconfig.open_client(endpoint, ident) as s:
                settle(0.3)
                s.put(f"{NS}/sim/truth/burn", burn)
                s.put(f"{NS}/sim/truth/state", b"forged")
                settle(0.2)
        assert scoring.got == {"sim/truth/state": [], "sim/truth/burn": []}
        with zconfig.open_client(endpoint, "device") as s:   # the simulator's own truth does arrive
            settle(0.3)
            s.put(f"{NS}/sim/truth/burn", burn)
            assert wait_for(lambda: scoring.got["sim/truth/burn"])
        assert scoring.got["sim/truth/burn"] == [burn]
        for ident in ("vision", "recorder"):   # and no other identity may even listen, the recorder included
            with zconfig.open_client(endpoint, ident) as spy:
                heard = []
                spy.declare_subscriber(f"{NS}/sim/truth/**", lambda s: heard.append(1))
                spy.declare_subscriber(f"{NS}/**", lambda s: heard.append(1))
                with zconfig.open_client(endpoint, "device") as dev:
                    settle(0.3)
                    dev.put(f"{NS}/sim/truth/burn", burn)
                    settle(0.3)
                assert heard == [], ident
    finally:
        scoring.close()


def test_tls_endpoint_needs_a_certificate_from_the_rig_ca(tmp_path):
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    la = Launcher(endpoint=ep, only=[], log_dir=tmp_path / "logs")
    la.start()
    try:
        ident = credentials.identity("device")
        conf = zconfig.client_config(ep, "device")
        conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(ident.ca)}))  # no cert
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf)
        stranger = tmp_path / "stranger"      # a certificate of another CA, the right password
        credentials.ensure(stranger)
        other = credentials.identity("device", stranger)
        conf = zconfig.client_config(ep, "device")
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": str(ident.ca), "enable_mtls": True,
            "connect_private_key": str(other.key), "connect_certificate": str(other.cert)}))
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf)
        # vision's certificate with the device's password is neither: the router's subject is the pair
        vision = credentials.identity("vision")
        conf = zconfig.client_config(ep, "device")
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": str(ident.ca), "enable_mtls": True,
            "connect_private_key": str(vision.key), "connect_certificate": str(vision.cert)}))
        mixed = zenoh.open(conf)
        got = Inbox(ep, "controller", "device/asap/pose")
        with zconfig.open_client(ep, "device") as dev:
            settle()
            mixed.put(f"{NS}/device/asap/pose", b"mixed")
            dev.put(f"{NS}/device/asap/pose", b"device")
            wait_for(lambda: got.got["device/asap/pose"])
            settle(0.3)
        assert got.got["device/asap/pose"] == [b"device"]
        got.close()
        mixed.close()
    finally:
        la.stop()
