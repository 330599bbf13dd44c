"""The web monitor's HTTP side (FastAPI, no zenoh): the page, its state, the cameras and commands.

- `GET /` the page; `GET /static/*` its script and style;
- `GET /api/state` the monitor's snapshot (services/monitor/model.py) as JSON;
- `POST /api/session` `{"command": "start" | "pause" | "resume" | "abort", ...}` sends `session/cmd`;
- `WS /ws` pushes the snapshot as text `state_hz` times a second; each camera's latest JPEG as a
  binary message: byte 0 the camera (0 left, 1 right), bytes 1-4 the frame's seq (uint32 LE), 5-6 and
  7-8 the full-size width and height in px (uint16 LE, what overlay pixels refer to), then the JPEG;
  and each vision result as text `{"vision": {"seq", "beam_px", "tip_px"}}`, so that the page draws
  the beam and tip found in the very frame it shows (the snapshot's rate would lag behind a moving beam).

A client that reads slowly gets the latest frame, never a backlog: each client's loop sends what is
newest when it is ready, so a slow browser costs frames, not memory.
"""
from __future__ import annotations

import asyncio
import json
import os
import struct
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable

from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from protocol import messages as m
from services.web.guard import Guard, GuardMiddleware

STATIC = Path(__file__).resolve().parent / "static"
SCENARIOS_DIR = Path(__file__).resolve().parents[2] / "configs" / "scenarios"
CAMERAS = ("left", "right")
FRAME_HEADER = struct.Struct("<BIHH")


def scenarios() -> list[str]:
    """The scenarios the simulator knows (configs/scenarios/*.yaml; base.yaml is what they share)."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.yaml") if p.stem != "base")


def session_command(body: dict, runs_dir: Path, current_out_dir: str = "") -> m.SessionCommand:
    """The `session/cmd` message a page request asks for; ValueError names what is wrong."""
    command = body.get("command")
    if command not in ("start", "pause", "resume", "abort"):
        raise ValueError(f"command must be start, pause, resume or abort, not {command!r}")
    request_id = int(time.time() * 1000) % 2**31
    if command != "start":
        return m.SessionCommand(command=command, scenario="", threshold_um=0.0, rate_hz=0.0, seed=0, pattern="",
                                out_dir=current_out_dir, request_id=request_id, until="")
    scenario = str(body.get("scenario") or "clamped")
    if scenario not in scenarios():
        raise ValueError(f"scenario {scenario!r}: one of {', '.join(scenarios())}")
    try:
        threshold_um = float(body.get("threshold_um", 100.0))
        rate_hz = float(body.get("rate_hz", 1.0))
        seed = int(body.get("seed", 1))
    except (TypeError, ValueError):
        raise ValueError("threshold_um and rate_hz must be numbers, seed an integer") from None
    problem = m.start_problem(scenario, threshold_um, rate_hz, seed)
    if problem:
        raise ValueError(f"{problem[0]}: {problem[1]}")
    pattern = str(body.get("pattern") or "").strip()
    if pattern:
        p = Path(pattern).expanduser().resolve()
        if not p.is_file():
            raise ValueError(f"pattern file {p}: not found on the monitor's machine")
        pattern = str(p)
    # the simulated rig, as `micron session` picks it (ignored by a real device)
    fidelity = str(body.get("fidelity") or os.environ.get("MICRON_FIDELITY") or "realistic")
    if fidelity not in ("realistic", "ideal"):
        raise ValueError(f"fidelity {fidelity!r}: realistic or ideal")
    out = runs_dir / datetime.now().strftime(f"%Y%m%d-%H%M%S-{scenario}-s{seed}-web")
    return m.SessionCommand(command="start", scenario=scenario, threshold_um=threshold_um, rate_hz=rate_hz,
                            seed=seed, pattern=pattern, out_dir=str(out.resolve()), request_id=request_id, until="",
                            fidelity=fidelity)


@dataclass(eq=False)  # hashed by identity: kept in a set
class _Client:
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    sent: dict = field(default_factory=dict)   # camera or "vision" -> version last sent


class Hub:
    """Between the node's thread (frames, model) and the server's event loop (clients)."""

    def __init__(self, snapshot: Callable[[], dict], command: Callable[[dict], dict],
                 clients_changed: Callable[[int], None] = lambda n: None, state_hz: float = 5.0):
        self.snapshot, self.command, self.clients_changed = snapshot, command, clients_changed
        self.state_period_s = 1.0 / state_hz
        self.latest: dict[str, tuple[int, bytes | str]] = {}   # camera or "vision" -> (version, message)
        self.lock = threading.Lock()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.clients: set[_Client] = set()
        self.sent_frames = 0
        self._state_cache: tuple[float, str] = (-1e9, "")

    # ------------------------------------------------------------ the node's side (any thread)
    def put_frame(self, camera: str, seq: int, width_px: int, height_px: int, jpeg: bytes) -> None:
        self._put(camera, seq, FRAME_HEADER.pack(CAMERAS.index(camera), seq % 2**32, width_px, height_px) + jpeg)

    def put_vision(self, seq: int, beam_px: list | None, tip_px: list | None) -> None:
        self._put("vision", seq, json.dumps({"vision": {"seq": seq, "beam_px": beam_px, "tip_px": tip_px}}))

    def _put(self, what: str, version: int, message: bytes | str) -> None:
        with self.lock:
            self.latest[what] = (version, message)
        loop = self.loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._wake_all)
            except RuntimeError:  # the loop closed meanwhile (stopping)
                pass

    # ------------------------------------------------------------ the loop's side
    def _wake_all(self) -> None:
        for c in self.clients:
            c.wake.set()

    def state_json(self) -> str:
        t, text = self._state_cache
        now = time.monotonic()
        if now - t >= self.state_period_s * 0.5:  # shared by every client within half a period
            text = json.dumps(self.snapshot(), allow_nan=False)
            self._state_cache = (now, text)
        return text

    async def serve_client(self, ws: WebSocket) -> None:
        await ws.accept()
        self.loop = asyncio.get_running_loop()
        client = _Client()
        self.clients.add(client)
        self.clients_changed(len(self.clients))
        closed = asyncio.create_task(_until_closed(ws))
        last_state = -1e9
        try:
            while not closed.done():
                try:
                    await asyncio.wait_for(client.wake.wait(), timeout=self.state_period_s)
                except asyncio.TimeoutError:
                    pass
                client.wake.clear()
                with self.lock:
                    latest = dict(self.latest)
                for what, (version, message) in latest.items():
                    if client.sent.get(what) != version:
                        client.sent[what] = version
                        if isinstance(message, bytes):
                            await ws.send_bytes(message)
                            self.sent_frames += 1
                        else:
                            await ws.send_text(message)
                if time.monotonic() - last_state >= self.state_period_s:
                    await ws.send_text(self.state_json())
                    last_state = time.monotonic()
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            pass  # the page went away
        finally:
            closed.cancel()
            self.clients.discard(client)
            self.clients_changed(len(self.clients))


async def _until_closed(ws: WebSocket) -> None:
    """Read (and ignore) what the page sends, until it disconnects."""
    try:
        while True:
            msg = await ws.receive()
            if msg.get("type") == "websocket.disconnect":
                return
    except (WebSocketDisconnect, RuntimeError):
        return


def create_app(hub: Hub, guard: Guard | None = None) -> FastAPI:
    """`guard`: the token, Host and Origin checks (services/web/guard.py) every request passes first."""
    app = FastAPI(title="micron web monitor", docs_url=None, redoc_url=None, openapi_url=None)
    if guard is not None:
        app.add_middleware(GuardMiddleware, guard=guard)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.get("/")
    async def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/state")
    async def state() -> JSONResponse:
        return JSONResponse(json.loads(hub.state_json()))

    @app.get("/api/scenarios")
    async def scenario_list() -> JSONResponse:
        return JSONResponse(scenarios())

    @app.post("/api/session")
    async def session(request: Request) -> JSONResponse:
        try:
            body = await request.json()
        except ValueError:
            raise HTTPException(400, "the body must be JSON") from None
        if not isinstance(body, dict):
            raise HTTPException(400, "the body must be a JSON object")
        try:
            return JSONResponse(hub.command(body))
        except ValueError as exc:
            raise HTTPException(400, str(exc)) from None

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await hub.serve_client(websocket)

    return app
