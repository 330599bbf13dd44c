"""`micron monitor`: the rig live in the terminal, refreshed in place; q or Ctrl-C quits.

A listener, not a service: it publishes nothing (no heartbeat), so it never shows in `micron status`.
Samples are decoded on zenoh's threads and queued; the screen's loop applies them to the model, reads
the keyboard and redraws.
"""
from __future__ import annotations

import argparse
import os
import queue
import signal
import select
import sys
import termios
import time
import tty

from rich.console import Console
from rich.live import Live

import protocol
from protocol import keys as K
from services import zconfig
from services.monitor import tui
from services.monitor.model import KEYS, MonitorModel


class Keys:
    """Single keys from a terminal's stdin without Enter (cbreak: Ctrl-C still raises SIGINT)."""

    def __init__(self, stream=sys.stdin):
        self.fd = stream.fileno() if stream.isatty() else None
        self.saved = None

    def __enter__(self) -> "Keys":
        if self.fd is not None:
            self.saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc) -> None:
        if self.saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)

    def read(self, timeout_s: float) -> str:
        if self.fd is None:
            time.sleep(timeout_s)
            return ""
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        return os.read(self.fd, 32).decode(errors="replace") if ready else ""


def run(args: argparse.Namespace) -> int:
    ns = args.ns or K.namespace()
    inbox: queue.Queue = queue.Queue()
    model = MonitorModel()
    rejected = [0]

    def subscriber(rel: str):
        cls = K.spec_for(rel, ns).msg

        def on_sample(sample) -> None:
            try:
                inbox.put(protocol.decode(sample.payload.to_bytes(), cls, str(sample.key_expr)))
            except protocol.DecodeError:
                rejected[0] += 1
        return on_sample

    console = Console()
    header = f"micron monitor: {ns} via {args.endpoint}"
    session = zconfig.open_client(args.endpoint, identity="monitor")
    subs = [session.declare_subscriber(K.key(rel, ns), subscriber(rel)) for rel in KEYS]
    deadline = time.monotonic() + args.seconds if args.seconds else None
    # Ctrl-C only raises a flag the loop reads each refresh: a KeyboardInterrupt raised wherever the
    # main thread happens to be (inside rich or a zenoh call) could leave the session half closed
    interrupted = [False]
    signal.signal(signal.SIGINT, lambda *_: interrupted.__setitem__(0, True))
    try:
        with Keys() as keys, Live(tui.render(model, header), console=console, auto_refresh=False,
                                  transient=False) as live:
            while (deadline is None or time.monotonic() < deadline) and not interrupted[0]:
                if "q" in keys.read(1.0 / args.refresh_hz).lower():
                    break
                while True:
                    try:
                        model.on_message(inbox.get_nowait())
                    except queue.Empty:
                        break
                extra = f"   ({rejected[0]} malformed samples dropped)" if rejected[0] else ""
                live.update(tui.render(model, header + extra), refresh=True)
    except KeyboardInterrupt:
        pass  # Ctrl-C is a way to quit, not an error
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    return 0
