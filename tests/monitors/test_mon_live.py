"""The monitors against a live rig: every service as a real process, the simulator in real time.

One rig serves the module (starting it costs ~20 s on two cores). Then:
- the Foxglove bridge advertises the namespace and relays JSON and CompressedImage to a client;
- a session started from the web page in headless Chromium, watched at once by the page, by
  `micron monitor` in a pseudo-terminal and by examples/monitor.py: frames arrive at >= 10 fps, the
  burn count rises, each monitor shows the burns; the web service's CPU is measured meanwhile;
- a second session started from the page is paused, resumed and aborted from it (the confirmation
  refused first).
Screenshots and the measured figures go to the test's folder, and to $MICRON_ARTIFACTS if set.
"""
from __future__ import annotations

import asyncio
import base64
import fcntl
import json
import os
import pty
import re
import shutil
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import jsonschema
import psutil
import pytest

from protocol import graph as svc
from orchestrator.cli.launcher import Launcher, free_port
from orchestrator.cli.watch import wait_for_services
from tests.conftest import ROOT

pytestmark = pytest.mark.slow

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
MICRON = str(Path(sys.executable).with_name("micron"))
TARGETS_UV_MM = [[-0.5, 0.0], [0.5, 0.0], [0.0, 0.6]]


class Rig:
    def __init__(self, base: Path):
        self.base = base
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.web_port, self.foxglove_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.web_port}/"
        self.pattern = base / "targets.json"
        self.pattern.write_text(json.dumps({"targets_mm": TARGETS_UV_MM}))
        self.artifacts = [base / "artifacts"] + ([Path(os.environ["MICRON_ARTIFACTS"])]
                                                 if os.environ.get("MICRON_ARTIFACTS") else [])
        for d in self.artifacts:
            d.mkdir(parents=True, exist_ok=True)
        # the recorder would write ~0.5 GB per session here and is not what is tested
        names = [s.name for s in svc.load()[1] if s.name != "recorder" and not s.optional]
        self.launcher = Launcher(endpoint=self.endpoint, only=names, log_dir=base / "logs", env={
            "MICRON_CLOCK": "realtime", "MICRON_WEB_PORT": str(self.web_port),
            "MICRON_FOXGLOVE_PORT": str(self.foxglove_port), "MICRON_RUNS_DIR": str(base / "runs"),
            # a real-time session: the quick calibration (tests/session-short.yaml is for lockstep only)
            "MICRON_SESSION_CONFIG": str(ROOT / "configs" / "session-quick.yaml")})

    def logs(self) -> str:
        d = self.base / "logs"
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2500:]}" for p in sorted(d.glob("*.log")))

    def save(self, name: str, data: bytes | str) -> None:
        for d in self.artifacts:
            (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = Rig(tmp_path_factory.mktemp("monitors"))
    r.launcher.start()
    try:
        names = r.launcher.names()
        beats = wait_for_services(names, r.endpoint, timeout_s=60)
        assert set(names) <= set(beats), f"silent: {set(names) - set(beats)}\n{r.logs()}"
        yield r
    finally:
        r.launcher.stop()


# ---------------------------------------------------------------- Foxglove bridge

async def _foxglove_client(port: int) -> dict:
    import websockets
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    got: dict = {}
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not {"device/status", "device/camera/left"} <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    channels[ch["topic"].split("/", 2)[2]] = ch
        got["channels"] = channels
        status, camera = channels["device/status"], channels["device/camera/left"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": status["id"]}, {"id": 2, "channelId": camera["id"]}]}))
        while time.monotonic() < deadline + 10 and not {1, 2} <= set(got):
            data = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(data, bytes) and data[0] == 1:   # message data: opcode, subscription, log time
                sub_id, log_ns = struct.unpack_from("<IQ", data, 1)
                got[sub_id] = (log_ns, data[13:])
        decode = DecoderFactory().decoder_for("protobuf", Schema(
            id=1, name=camera["schemaName"], encoding="protobuf", data=base64.b64decode(camera["schema"])))
        got["image"] = decode(got[2][1])
        got["status"] = json.loads(got[1][1])
    return got


def test_foxglove_bridge_relays_json_and_images(rig):
    got = asyncio.run(_foxglove_client(rig.foxglove_port))
    channels = got["channels"]
    status = channels["device/status"]
    assert status["encoding"] == "json" and status["schemaEncoding"] == "jsonschema"
    assert status["schemaName"] == "micron.DeviceStatus"
    assert channels["device/camera/left"]["schemaName"] == "foxglove.CompressedImage"
    assert {"session/state", "session/plan", "controller/state", "vision/result", "web/heartbeat"} <= set(channels)
    assert not any(t.startswith("sim/truth") for t in channels), "simulator truth is not relayed"
    jsonschema.Draft202012Validator(json.loads(status["schema"])).validate(got["status"])
    assert got["status"]["driver"] == "sim" and got["status"]["state"] == "active"
    img = got["image"]
    assert img.format == "jpeg" and img.frame_id == "camera_left" and img.data[:2] == b"\xff\xd8"
    assert abs(img.timestamp.ToNanoseconds() - time.time_ns()) < 60e9


# ---------------------------------------------------------------- a terminal in a pseudo-terminal

class Terminal:
    """`micron monitor` on a pty of 160×50, its output collected, keys typed into it."""

    def __init__(self, endpoint: str):
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 160, 0, 0))

        def controlling_tty() -> None:   # so that Ctrl-C on the pty is a SIGINT, as in a terminal
            os.setsid()
            fcntl.ioctl(0, termios.TIOCSCTTY, 0)

        self.proc = subprocess.Popen([MICRON, "monitor", "--endpoint", endpoint], stdin=slave, stdout=slave,
                                     stderr=slave, preexec_fn=controlling_tty,
                                     env=dict(os.environ, TERM="xterm-256color"))
        os.close(slave)
        self.raw = bytearray()
        self.thread = threading.Thread(target=self._drain, daemon=True)
        self.thread.start()

    def _drain(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:
                return
            if not chunk:
                return
            self.raw += chunk

    def text(self) -> str:
        return re.sub(r"\x1b\[[0-9;?]*[ -/]*[@-~]", "", bytes(self.raw).decode(errors="replace"))

    def wait_for(self, needle: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.text():
                return True
            time.sleep(0.1)
        return False

    def type(self, keys: bytes) -> int | None:
        os.write(self.master, keys)
        try:
            return self.proc.wait(timeout=8)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return None
        finally:
            self.thread.join(timeout=2)
            os.close(self.master)


def test_terminal_monitor_quits_on_ctrl_c(rig):
    term = Terminal(rig.endpoint)
    assert term.wait_for("alive", 15), term.text()[-2000:]
    assert term.type(b"\x03") == 0, term.text()[-2000:]
    assert "Traceback" not in term.text()


# ---------------------------------------------------------------- the web page

def _browser():
    from playwright.sync_api import sync_playwright
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: `sudo apt-get install chromium` (Debian's package; `make test` "
                    "as root installs it)", pytrace=False)
    pw = sync_playwright().start()
    return pw, pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def _page_state(page) -> dict:
    return page.evaluate("""() => { const s = window.monitorStats, l = s.last || {};
        return {frames: s.frames, fps: s.fps, phase: l.session ? l.session.phase : null,
                out_dir: l.session ? l.session.out_dir : null, progress: l.progress || null,
                feed: l.feed || null}; }""")


def _wait_page(page, until, timeout_s: float, every_s: float = 0.25, on_poll=None) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = _page_state(page)
        if on_poll is not None:
            on_poll(st)
        if until(st) or time.monotonic() > deadline:
            return st
        time.sleep(every_s)


def test_a_session_started_watched_and_aborted_from_the_web_page(rig):
    example = subprocess.Popen([sys.executable, str(ROOT / "examples" / "monitor.py"), "--connect", rig.endpoint,
                                "--until-done", "--timeout", "300"], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, cwd=rig.base)
    term = Terminal(rig.endpoint)
    web = psutil.Process(rig.launcher.procs["web"].pid)
    pw, browser = _browser()
    try:
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        from services.security.credentials import web_token
        page.goto(f"{rig.url}?token={web_token()}")   # the address `micron up` prints
        st = _wait_page(page, lambda s: s["frames"]["left"] > 5 and s["frames"]["right"] > 5, 20)
        assert st["frames"]["left"] > 5 and st["frames"]["right"] > 5, f"no frames on the page: {st}\n{rig.logs()}"

        # ---- a session from the Start button, watched to the end
        page.fill("#pattern", str(rig.pattern))
        # not the seed the rig started with (1): the orchestrator then cannot take a device status sent
        # before the simulator's reset for one after it (a race in the reset handshake, reported)
        page.fill("#seed", "2")
        cpu0, wall0, frames0, feed0 = sum(web.cpu_times()[:2]), time.monotonic(), dict(st["frames"]), st["feed"]
        page.click("#start")
        burnt_seen: list[int] = []
        fps_seen: list[float] = []

        def watch(s):
            if s["progress"] and (not burnt_seen or burnt_seen[-1] != s["progress"]["burnt"]) \
                    and s["phase"] not in (None, "idle"):
                burnt_seen.append(s["progress"]["burnt"])
            if time.monotonic() - wall0 > 3:
                fps_seen.append(min(s["fps"]["left"], s["fps"]["right"]))
            if s["phase"] == "treat" and s["progress"]["burnt"] >= 1 and not watch.shot:
                watch.shot = True
                rig.save("web-monitor-treat.png", page.screenshot())
        watch.shot = False
        st = _wait_page(page, lambda s: s["phase"] in ("done", "aborted") and s["out_dir"] and "web" in s["out_dir"],
                        # ~60 s on a quiet machine; 2-3x that while the rest of the suite loads both cores
                        240, on_poll=watch)
        wall = time.monotonic() - wall0
        cpu = sum(web.cpu_times()[:2]) - cpu0
        assert st["phase"] == "done", f"{st}\n{rig.logs()}"
        time.sleep(1.5)   # the last state (scores) reaches the page
        st = _page_state(page)
        rig.save("web-monitor-done.png", page.screenshot())

        fps_avg = {c: (st["frames"][c] - frames0[c]) / wall for c in ("left", "right")}
        source = {c: (st["feed"]["received"][c] - feed0["received"][c]) / wall for c in ("left", "right")}
        figures = {"session_wall_s": round(wall, 1), "web_cpu_percent_of_one_core": round(100 * cpu / wall, 1),
                   "page_fps_average": {c: round(v, 1) for c, v in fps_avg.items()},
                   "camera_fps_average": {c: round(v, 1) for c, v in source.items()},
                   "page_fps_min_sampled": round(min(fps_seen), 1) if fps_seen else None,
                   "burn_counts_seen": burnt_seen, "load_average_1min": os.getloadavg()[0]}
        rig.save("figures.json", json.dumps(figures, indent=2))
        print("web monitor figures:", json.dumps(figures))
        # 10 fps or more; a simulator starved of CPU (on a loaded 2-core machine it renders fewer than
        # 30 frames a second) bounds what any monitor can show: then at least half the frames it makes
        # (the page and the relay share the starved cores too: 0.69 of them was seen at load 25)
        for c in ("left", "right"):
            assert fps_avg[c] >= min(10.0, 0.5 * source[c]), figures
        assert burnt_seen[-1] == len(TARGETS_UV_MM) and len(set(burnt_seen)) >= 2 \
            and burnt_seen == sorted(burnt_seen), f"the burn count should rise: {burnt_seen}"
        scored = page.eval_on_selector_all("#plan g.burnt", "gs => gs.map(g => g.dataset.error)")
        assert len(scored) == len(TARGETS_UV_MM) and all(float(e) >= 0 for e in scored), scored
        assert page.inner_text("#progress") == f"burns {len(TARGETS_UV_MM)} / {len(TARGETS_UV_MM)}"
        assert not errors, errors

        # ---- the terminal monitor saw it; q quits
        text = term.text()
        assert f"{len(TARGETS_UV_MM)} of {len(TARGETS_UV_MM)}" in text and "treat" in text, text[-3000:]
        assert "d_tip" in text and "beam error" in text and "interlock refusals" in text
        assert re.search(r"web\W+alive", text) and re.search(r"controller\W+alive", text), text[-3000:]
        assert term.type(b"q") == 0
        term = None

        # ---- the stand-alone example saw it
        out, _ = example.communicate(timeout=30)
        assert example.returncode == 0, out
        assert "phase treat" in out and "phase done" in out, out
        assert len(re.findall(r"burn \d+ on target \d+ at \(.*\) mm: aim error \d+\.\d um", out)) == len(TARGETS_UV_MM), out
        assert "scored target" in out and "from truth" in out, out
        rig.save("example-monitor.txt", out)

        # ---- a second session, aborted from the page: refusing the confirmation sends nothing
        page.fill("#seed", "3")
        page.click("#start")
        st = _wait_page(page, lambda s: s["phase"] == "calibrate", 30)
        assert st["phase"] == "calibrate", st
        page.click("#pause")
        st = _wait_page(page, lambda s: s["phase"] == "paused", 15)
        assert st["phase"] == "paused" and page.inner_text("#pause") == "Resume", st
        page.click("#pause")
        st = _wait_page(page, lambda s: s["phase"] == "calibrate", 15)
        assert st["phase"] == "calibrate", st
        dialogs: list[str] = []
        page.once("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.click("#abort")
        time.sleep(1.5)
        assert _page_state(page)["phase"] == "calibrate" and dialogs and "Abort" in dialogs[0]
        page.once("dialog", lambda d: d.accept())
        page.click("#abort")
        st = _wait_page(page, lambda s: s["phase"] == "aborted", 20)
        assert st["phase"] == "aborted", f"{st}\n{rig.logs()}"
        rig.save("web-monitor-aborted.png", page.screenshot())
    finally:
        browser.close()
        pw.stop()
        if term is not None:
            term.type(b"q")
        if example.poll() is None:
            example.kill()
