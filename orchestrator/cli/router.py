"""`micron router`: a Zenoh router inside zenoh-python (no zenohd binary needed locally)."""
from __future__ import annotations

import argparse
import os
import signal
import threading


def cmd_router(args: argparse.Namespace) -> int:
    """Run a Zenoh router inside zenoh-python until SIGTERM or Ctrl-C."""
    import zenoh
    from services import zconfig

    conf = zconfig.router_config(args.listen)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(conf)
    print(f"router: listening on {conf.get_json('listen/endpoints')}", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    os._exit(0)  # zenoh's runtime threads must not keep the process alive


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("router", help=cmd_router.__doc__)
    r.add_argument("--listen", default=None, help="endpoints, e.g. tcp/0.0.0.0:7447")
    r.set_defaults(func=cmd_router)
