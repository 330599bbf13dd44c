"""`micron router`: a Zenoh router inside zenoh-python (no zenohd binary needed locally).

Secured (the default, MICRON_SECURITY), it creates the credentials on first start, authenticates
every client and enforces the permissions generated from the graph (protocol/acl.py). It
publishes `router/heartbeat` and `router/status`; with MICRON_ROUTER_AUDIT=1 (the default; `micron
session` turns it off for its own accelerated set) the status counts what it refused, by identity and
key, which `micron status` prints. Counting reads zenoh's per-message trace log, which costs the
lockstep round trip more than the enforcement does (orchestrator/bench/security_bench.py).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time


def cmd_router(args: argparse.Namespace) -> int:
    """Run a Zenoh router inside zenoh-python until SIGTERM or Ctrl-C."""
    import zenoh

    import protocol
    from protocol import keys as K
    from protocol import messages as m
    from services import zconfig
    from services.security.router_log import LOG_DIRECTIVE, RefusalTap

    try:
        conf = zconfig.router_config(args.listen)
    except zconfig.CredentialError as exc:
        print(f"router: {exc}", file=sys.stderr)
        return 2
    tap = None
    if zconfig.secured() and os.environ.get("MICRON_ROUTER_AUDIT", "1") != "0":
        tap = RefusalTap()
        tap.start()
        zenoh.init_log_from_env_or(LOG_DIRECTIVE)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(conf)
    secured = "secured: usernames" + (" and mutual TLS" if "tls/" in conf.get_json("listen/endpoints") else "") \
        + ", access control from the graph" + (", refusals counted" if tap else "") \
        if zconfig.secured() else "NOT SECURED (MICRON_SECURITY=off)"
    print(f"router: listening on {conf.get_json('listen/endpoints')}, {secured}", flush=True)
    started = time.monotonic()
    ns = K.namespace()
    try:
        while not stop.wait(1.0):
            refused = tap.snapshot() if tap else {}
            session.put(K.key("router/heartbeat", ns), m.Heartbeat(
                service="router", pid=os.getpid(), version=protocol.__version__,
                uptime_s=time.monotonic() - started, wall_ns=time.time_ns(),
                rejected=sum(refused.values())).encode())
            session.put(K.key("router/status", ns), m.ServiceStatus(
                service="router", rejected_by_key=refused, last_error="", stats={"secured": zconfig.secured(), "audit": bool(tap)}).encode())
    finally:
        session.close()
    os._exit(0)  # zenoh's runtime threads must not keep the process alive


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("router", help=cmd_router.__doc__)
    r.add_argument("--listen", default=None, help="endpoints, e.g. tls/0.0.0.0:7447 (plain tcp only on loopback)")
    r.set_defaults(func=cmd_router)
