"""Counting what the router refuses. Zenoh drops a refused message without telling anyone; its access
control says so only in its trace log (per message: "<zid> is unauthorized to Put (ingress) on <key>").
The router process points that log, which zenoh writes to standard output, into a pipe and counts the
refused puts and deletes here by identity and key; every other line goes on to the real standard output.

The text is zenoh 1.10's (pyproject pins <1.11); tests/security checks that the count moves.
"""
from __future__ import annotations

import os
import re
import sys
import threading
from collections import Counter

LOG_DIRECTIVE = "warn,zenoh::net::routing::interceptor::access_control=trace"
_ANSI = re.compile(rb"\x1b\[[0-9;]*m")
_SUBJECT = re.compile(rb"access_control: ([0-9a-f]+) on (\S+) is")
_DECISION = re.compile(rb"([0-9a-f]{8,32})(?: on \S+)? is (un)?authorized to (.+?) \((ingress|egress)\) on (\S+)")
_NAME = re.compile(rb"(?:Username|CertCommonName)\(([^)]*)\)")


class RefusalTap:
    def __init__(self) -> None:
        self.refused: Counter = Counter()       # "identity message key" -> count
        self.lock = threading.Lock()
        self.who: dict[bytes, str] = {}         # zid -> identity
        self._thread: threading.Thread | None = None
        self._prev: tuple[bytes, bytes, bytes] | None = None

    def feed_line(self, line: bytes) -> bool:
        """Count one log line; False when it is not the access control's (then it is passed on)."""
        if b"access_control" not in line:
            return False
        line = _ANSI.sub(b"", line)
        m = _SUBJECT.search(line)
        if m and m.group(1) not in self.who:
            names = _NAME.findall(m.group(2))
            self.who[m.group(1)] = names[0].decode(errors="replace") if names else "unauthenticated"
        d = _DECISION.search(line)
        if d is None:
            return True
        zid, refused, kind, flow, key = d.groups()
        cached = b"Using cached result" in line
        prev = self._prev
        if not cached:
            self._prev = (zid, kind, key)
        if refused and flow == b"ingress" and kind in (b"Put", b"Delete"):
            # When a key is first declared, zenoh decides every kind at once (Query, Reply, Put, Delete,
            # ... in that order) without a message: a Put after a Reply, a Delete after a Put on the same
            # key is that, not a message.
            burst = not cached and prev is not None and prev[0] == zid and prev[2] == key and \
                prev[1] == (b"Reply" if kind == b"Put" else b"Put")
            if not burst:
                who = self.who.get(zid, zid.decode()[:8])
                with self.lock:
                    self.refused[f"{who} {kind.decode().lower()} {key.decode(errors='replace')}"] += 1
        return True

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return dict(self.refused)

    def start(self) -> None:
        """Redirect fd 1 into the tap (before zenoh's log is initialised); Python's stdout keeps the real one."""
        real = os.dup(1)
        r, w = os.pipe()
        os.dup2(w, 1)
        os.close(w)
        sys.stdout = os.fdopen(real, "w", buffering=1)
        out = os.fdopen(os.dup(real), "wb", buffering=0)

        def pump() -> None:
            rest = b""
            with os.fdopen(r, "rb", buffering=0) as pipe:
                while True:
                    chunk = pipe.read(1 << 16)
                    if not chunk:
                        return
                    data = rest + chunk
                    cut = data.rfind(b"\n") + 1
                    data, rest = data[:cut], data[cut:]
                    # the common case, every line an authorised message: decided in C, not line by line
                    if b"unauthorized" not in data and data.count(b"\n") == data.count(b"access_control:"):
                        continue
                    lines = data.split(b"\n")[:-1]
                    passed = [ln for ln in lines if not self.feed_line(ln)]
                    if passed:
                        out.write(b"\n".join(passed) + b"\n")

        self._thread = threading.Thread(target=pump, name="router-log", daemon=True)
        self._thread.start()
