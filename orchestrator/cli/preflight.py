"""Errors that say what to do: one line naming the problem and the fix, instead of a traceback.

`explain(exc)` turns the errors a person can fix (no router where one is expected, a port taken,
a router that did not start) into that line; `cli.main` prints it and exits 2. Anything else is a
bug and keeps its traceback. `port_in_use` and `monitor_ports` are the checks a command makes
before starting processes.
"""
from __future__ import annotations

import os
import socket

ROUTER_START_S = 45.0     # wall seconds for the router to listen (a loaded machine imports slowly)


class UserError(Exception):
    """A problem with the set-up, not the code: the message is the whole story (problem and fix)."""


def port_in_use(host: str, port: int) -> bool:
    """Does something accept connections there?"""
    try:
        with socket.create_connection((host, port), timeout=0.3):
            return True
    except OSError:
        return False


def monitor_ports() -> list[str]:
    """One warning per monitor whose port is taken (the monitor would retry, unreachable, all session)."""
    warnings = []
    for name, var, default in (("web monitor", "MICRON_WEB_PORT", 8080), ("Foxglove bridge", "MICRON_FOXGLOVE_PORT", 8765)):
        try:
            port = int(os.environ.get(var, default))
        except ValueError:
            continue
        if port_in_use("127.0.0.1", port):
            warnings.append(f"{name}: port {port} is in use by another program, so it cannot serve this session; "
                            f"set {var} to a free port (e.g. {var}={port + 1}) to watch it")
    return warnings


def _endpoint(text: str) -> str:
    """The endpoint a zenoh message names, e.g. 'tcp/127.0.0.1:7447' (else '')."""
    import re
    m = re.search(r"(tcp|udp|tls|quic)/[\w.\-\[\]:]+:\d+", text)
    return m.group(0) if m else ""


def explain(exc: BaseException) -> str | None:
    if isinstance(exc, UserError):
        return str(exc)
    text = str(exc)
    if type(exc).__name__ == "ZError":
        ep = _endpoint(text) or os.environ.get("MICRON_ZENOH_CONNECT", "tcp/127.0.0.1:7447")
        if "Unable to connect" in text:
            return (f"cannot reach a Zenoh router at {ep}: nothing answers there. Start the rig with `micron up` "
                    f"(or only a router: `micron router`), or set MICRON_ZENOH_CONNECT to where yours listens")
        if "listener" in text.lower() or "address already in use" in text.lower():
            return (f"cannot listen on {ep}: the port is in use (another router or program). Choose a free one: "
                    f"MICRON_ZENOH_LISTEN=tcp/127.0.0.1:PORT and MICRON_ZENOH_CONNECT to the same")
    return None
