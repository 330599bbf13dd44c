"""The web monitor's guard: the checks alone, then the real service behind a real router."""
from __future__ import annotations

import asyncio
import http.client
import json
import time

import pytest

from orchestrator.cli.launcher import free_port
from services import zconfig
from services.security import credentials
from services.web.guard import Guard
from tests.conftest import service_logs

T = "s3cret-token"
G = Guard(T)
HOST = {"host": "127.0.0.1:8080"}
SAME = {**HOST, "origin": "http://127.0.0.1:8080", "cookie": f"micron_token={T}"}


def test_guard_checks():
    assert G.check("http", "GET", "/", "", HOST).status == 401
    v = G.check("http", "GET", "/", f"token={T}", HOST)
    assert v.status == 0 and v.set_cookie
    assert G.check("http", "GET", "/", "token=wrong", HOST).status == 401
    assert G.check("http", "GET", "/api/state", "", {**HOST, "cookie": f"micron_token={T}"}).status == 0
    assert G.check("http", "GET", "/api/state", "", {**HOST, "authorization": f"Bearer {T}"}).status == 0
    assert G.check("http", "GET", "/", f"token={T}", {"host": "evil.example:8080"}).status == 403   # rebinding
    post = {**SAME, "content-type": "application/json"}
    assert G.check("http", "POST", "/api/session", "", post).status == 0
    assert G.check("http", "POST", "/api/session", "", {**post, "origin": "http://evil.example"}).status == 403
    assert G.check("http", "POST", "/api/session", "", {**post, "origin": "http://127.0.0.1:9999"}).status == 403
    assert G.check("http", "POST", "/api/session", "", {**post, "sec-fetch-site": "cross-site"}).status == 403
    for form in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"):
        assert G.check("http", "POST", "/api/session", "", {**SAME, "content-type": form}).status == 415
    assert G.check("websocket", "GET", "/ws", "", {**SAME}).status == 0
    assert G.check("websocket", "GET", "/ws", "", {**SAME, "origin": "http://evil.example"}).status == 403
    no_origin = dict(SAME)
    no_origin.pop("origin")
    assert G.check("websocket", "GET", "/ws", "", no_origin).status == 403


def _request(port, method, path, headers, body=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request(method, path, body=body, headers=headers)
    r = c.getresponse()
    return r.status, dict(r.getheaders()), r.read()


def test_the_web_service_asks_for_its_token_and_refuses_other_sites(endpoint, launch, tmp_path):
    port = free_port()
    la = launch(only=["web"], env={"MICRON_WEB_PORT": str(port), "MICRON_RUNS_DIR": str(tmp_path / "runs")})
    token = credentials.web_token()
    host = f"127.0.0.1:{port}"
    deadline = time.monotonic() + 45
    status = None
    while time.monotonic() < deadline:
        try:
            status, _, _ = _request(port, "GET", "/", {"Host": host})
            break
        except OSError:
            time.sleep(0.2)
    assert status == 401, service_logs(tmp_path)
    status, headers, _ = _request(port, "GET", f"/?token={token}", {"Host": host})
    assert status == 303 and "HttpOnly" in headers["set-cookie"] and "SameSite=Strict" in headers["set-cookie"]
    cookie = headers["set-cookie"].split(";")[0]
    assert _request(port, "GET", "/", {"Host": host, "Cookie": cookie})[0] == 200
    assert _request(port, "GET", "/", {"Host": f"evil.example:{port}", "Cookie": cookie})[0] == 403

    heard = []
    with zconfig.open_client(endpoint, "orchestrator") as orch:
        orch.declare_subscriber("micron/rig0/session/cmd", lambda s: heard.append(s.payload.to_bytes()))
        time.sleep(0.6)
        abort = json.dumps({"command": "abort"})
        foreign = {"Host": host, "Cookie": cookie, "Origin": "http://evil.example", "Content-Type": "application/json"}
        assert _request(port, "POST", "/api/session", foreign, abort)[0] == 403
        form = {"Host": host, "Origin": "http://evil.example", "Content-Type": "text/plain"}   # a cross-site form
        assert _request(port, "POST", "/api/session", form, abort)[0] in (403, 415)
        same_form = {"Host": host, "Cookie": cookie, "Origin": f"http://{host}", "Content-Type": "text/plain"}
        assert _request(port, "POST", "/api/session", same_form, abort)[0] == 415
        nocookie = {"Host": host, "Origin": f"http://{host}", "Content-Type": "application/json"}
        assert _request(port, "POST", "/api/session", nocookie, abort)[0] == 401
        time.sleep(0.8)
        assert heard == [], "a refused request reached session/cmd"
        good = {"Host": host, "Cookie": cookie, "Origin": f"http://{host}", "Content-Type": "application/json"}
        assert _request(port, "POST", "/api/session", good, abort)[0] == 200
        deadline = time.monotonic() + 8
        while not heard and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(heard) == 1, "the page's own abort did not reach session/cmd"

    import websockets

    async def ws(origin):
        try:
            async with websockets.connect(f"ws://{host}/ws", origin=origin,
                                          additional_headers={"Cookie": cookie}) as c:
                return isinstance(await asyncio.wait_for(c.recv(), 10), (str, bytes))
        except websockets.exceptions.InvalidStatus as exc:
            return exc.response.status_code

    assert asyncio.run(ws("http://evil.example")) == 403
    assert asyncio.run(ws(f"http://{host}")) is True
    assert not la.dead(), service_logs(tmp_path)
