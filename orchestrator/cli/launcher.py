"""Start the router and every declared service as its own OS process; stop them all, no orphans.

The launcher is what `micron up` and `micron session` use locally; docker-compose.yml runs the same
commands from the same list (configs/services.yaml).
"""
from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol import graph as svc
from services import zconfig
from services.device.node import hosts_controller
from services.security import credentials

log = logging.getLogger("micron.launcher")


def micron_argv(command: tuple[str, ...]) -> list[str]:
    """`micron ...` from the list, run with this interpreter's environment (the venv)."""
    assert command[0] == "micron"
    exe = Path(sys.executable).with_name("micron")
    head = [str(exe)] if exe.exists() else [sys.executable, "-m", "orchestrator.cli"]
    return head + list(command[1:])


def _die_with_parent() -> None:
    """Children get SIGTERM if the launcher itself dies (even by SIGKILL): no orphans."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def endpoint_port(endpoint: str) -> tuple[str, int]:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    return host, int(port)


def wait_port(host: str, port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Launcher:
    endpoint: str = "tcp/127.0.0.1:7447"
    env: dict[str, str] = field(default_factory=dict)
    only: list[str] | None = None          # a subset of the services, in list order
    extra: list[str] = field(default_factory=list)   # optional services to start too
    log_dir: Path | None = None            # each process's stdout/stderr, else inherited
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def child_env(self) -> dict[str, str]:
        env = dict(os.environ)
        # One BLAS thread per service: threaded reductions sum in a varying order, which makes a
        # seeded accelerated run differ in the last bits (and Nelder-Mead then lands elsewhere);
        # the services are many processes on few cores anyway.
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        env.update(self.env)
        env["MICRON_ZENOH_CONNECT"] = self.endpoint
        env["MICRON_ZENOH_LISTEN"] = self.endpoint
        return env

    def _spawn(self, name: str, command: tuple[str, ...]) -> None:
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")
        self.procs[name] = subprocess.Popen(micron_argv(command), env=self.child_env(), stdout=out,
                                            stderr=subprocess.STDOUT if out else None,
                                            preexec_fn=_die_with_parent, stdin=subprocess.DEVNULL)

    def start(self, router: bool = True, timeout_s: float = 15.0) -> None:
        router_cmd, services = svc.load()
        if zconfig.secured():   # made once, before any process looks for them
            credentials.ensure()
        if router:
            self._spawn("router", router_cmd)
            host, port = endpoint_port(self.endpoint)
            if not wait_port(host, port, timeout_s):
                self.stop()
                raise RuntimeError(f"the router did not listen on {self.endpoint} within {timeout_s} s")
        hosted = hosts_controller(self.child_env()) and (self.only is None or "hardware_sim" in self.only)
        for s in services:
            wanted = s.name in self.only if self.only is not None else (not s.optional or s.name in self.extra)
            if s.name == "controller" and hosted:
                continue      # it runs inside hardware_sim's process
            if wanted:
                self._spawn(s.name, s.command)

    def names(self) -> list[str]:
        return [n for n in self.procs if n != "router"]

    def dead(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, timeout_s: float = 8.0) -> dict[str, int]:
        """SIGTERM the services (then the router), SIGKILL what has not exited in time."""
        order = [n for n in self.procs if n != "router"] + (["router"] if "router" in self.procs else [])
        for phase in (order[:-1], order[-1:]) if "router" in self.procs else (order,):
            for n in phase:
                p = self.procs[n]
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            for n in phase:
                p = self.procs[n]
                try:
                    p.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop on SIGTERM in %.0f s: killing it", n, timeout_s)
                    p.kill()
                    p.wait()
        return {n: p.returncode for n, p in self.procs.items()}
