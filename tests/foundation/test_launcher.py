"""`micron up` as real processes with a real router: heartbeats, rejection counting, clean stop."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import zenoh

from protocol import graph as svc
from services import zconfig
from tests.conftest import ROOT


def _children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True).stdout
    tree: dict[int, list[int]] = {}
    for line in out.splitlines():
        p, pp = map(int, line.split())
        tree.setdefault(pp, []).append(p)
    found, todo = set(), [pid]
    while todo:
        for c in tree.get(todo.pop(), []):
            found.add(c)
            todo.append(c)
    return found


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purpose
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"


def _plain(endpoint: str, identity: str) -> zenoh.Config:
    """A plain zenoh-python client, nothing of the project's but an identity's password (`micron up` made it)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    password = (ROOT / ".micron" / "identities" / identity / "password").read_text().strip()
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": identity, "password": password}))
    return conf


def test_up_heartbeats_rejects_and_stops_cleanly(endpoint, tmp_path):
    _, services = svc.load()
    names = {s.name for s in services if not s.optional}    # what `micron up` starts unasked
    env = dict(os.environ, MICRON_ZENOH_CONNECT=endpoint, MICRON_ZENOH_LISTEN=endpoint)
    up = subprocess.Popen([str(ROOT / ".venv/bin/micron") if (ROOT / ".venv/bin/micron").exists() else sys.executable,
                           *([] if (ROOT / ".venv/bin/micron").exists() else ["-m", "orchestrator.cli"]),
                           "up", "--endpoint", endpoint, "--timeout", "90"], env=env, cwd=ROOT,
                          stdout=open(tmp_path / "up.log", "wb"), stderr=subprocess.STDOUT)
    try:
        beats: dict[str, dict] = {}
        # `up` waits 20 s for heartbeats unless told; on a loaded machine nine services start slower
        deadline = time.monotonic() + 100
        password = ROOT / ".micron" / "identities" / "orchestrator" / "password"
        while not password.exists() and time.monotonic() < deadline:   # `micron up` makes it as it starts
            time.sleep(0.1)
        conf = _plain(endpoint, "orchestrator")   # the one identity that may write controller/cmd
        opened = None
        while opened is None and time.monotonic() < deadline:
            try:
                opened = zenoh.open(conf)
            except zenoh.ZError:
                time.sleep(0.2)
        assert opened is not None, "could not reach the router"
        with opened as s:
            s.declare_subscriber("micron/rig0/*/heartbeat",
                                 lambda x: beats.__setitem__(str(x.key_expr).split("/")[2],
                                                             msgpack.unpackb(x.payload.to_bytes())))
            while time.monotonic() < deadline and not names <= set(beats):   # the router beats too
                time.sleep(0.1)
            assert names <= set(beats), f"no heartbeat from {names - set(beats)}; log:\n{(tmp_path / 'up.log').read_text()}"
            for name in names:
                assert beats[name]["pid"] > 0 and beats[name]["schema"] == "micron.Heartbeat"

            # a malformed message on the controller's input key is counted, and the service lives on
            for payload in (b"\xc1garbage", msgpack.packb({"schema": "micron.AsapPose", "schema_version": 1})):
                s.put("micron/rig0/controller/cmd", payload)
            statuses: dict[str, dict] = {}
            viewer = zenoh.open(_plain(endpoint, "foxglove"))   # one that reads */status
            viewer.declare_subscriber("micron/rig0/controller/status",
                                 lambda x: statuses.__setitem__("c", msgpack.unpackb(x.payload.to_bytes())))
            deadline2 = time.monotonic() + 10
            while time.monotonic() < deadline2 and statuses.get("c", {}).get("rejected_by_key", {}).get(
                    "micron/rig0/controller/cmd", 0) < 2:
                time.sleep(0.1)
            assert statuses["c"]["rejected_by_key"]["micron/rig0/controller/cmd"] == 2
            assert "controller/cmd" in statuses["c"]["last_error"]
            before = beats["controller"]["uptime_s"]
            time.sleep(1.5)
            assert beats["controller"]["uptime_s"] > before, "the controller stopped heartbeating"
            viewer.close()
        pids = _children(up.pid)
        assert len(pids) >= len(names) + 1
    finally:
        up.send_signal(signal.SIGTERM)
        code = up.wait(timeout=30)
    assert code == 0, (tmp_path / "up.log").read_text()
    time.sleep(0.5)
    left = [p for p in pids if _alive(p)]
    assert not left, f"processes left behind: {left}"
