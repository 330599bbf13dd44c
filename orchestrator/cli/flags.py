"""The connection flags every verb that talks to a rig shares (as zenoh-python's examples share one
helper): `--endpoint` (the router, default MICRON_ZENOH_CONNECT) and `--ns` (the key namespace)."""
from __future__ import annotations

import argparse
import os

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def default_endpoint() -> str:
    return os.environ.get("MICRON_ZENOH_CONNECT", DEFAULT_ENDPOINT)


def add_connection_flags(p: argparse.ArgumentParser, *, ns: bool = False) -> None:
    p.add_argument("--endpoint", default=default_endpoint(),
                   help="the Zenoh router to connect to (default MICRON_ZENOH_CONNECT or %s)" % DEFAULT_ENDPOINT)
    if ns:
        p.add_argument("--ns", default=None, help="namespace (default MICRON_NAMESPACE or micron/rig0)")
