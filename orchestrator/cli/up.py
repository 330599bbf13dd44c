"""`micron up`: the router and every service of the graph; Ctrl-C or SIGTERM stops them all."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from orchestrator.cli.flags import add_connection_flags
from services import zconfig


def cmd_up(args: argparse.Namespace) -> int:
    """Start the router and every service; Ctrl-C or SIGTERM stops them all."""
    from orchestrator.cli.launcher import Launcher
    from orchestrator.cli.watch import print_status, wait_for_services

    launcher = Launcher(endpoint=args.endpoint, env=service_env(args), log_dir=args.log_dir,
                        extra=["ros2"] if args.ros2 else [])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    launcher.start(router=not args.no_router)
    code = 0
    try:
        beats = wait_for_services(launcher.names(), endpoint=args.endpoint, timeout_s=args.timeout)
        print_status(beats, launcher.names())
        missing = [n for n in launcher.names() if n not in beats]
        if missing:
            print(f"up: no heartbeat from {', '.join(missing)}", file=sys.stderr)
            code = 1
        if zconfig.secured() and not code and "web" in launcher.names():
            from services.security import credentials
            port = os.environ.get("MICRON_WEB_PORT", "8080")
            print(f"up: web monitor http://127.0.0.1:{port}/?token={credentials.web_token()}", flush=True)
        if args.check or code:
            return code
        print("up: running; Ctrl-C stops every service", flush=True)
        while not stop.wait(0.5):
            dead = {n: c for n, c in launcher.dead().items()}
            if dead:
                print(f"up: exited: {dead}", file=sys.stderr)
                code = 1
                break
        return code
    finally:
        codes = launcher.stop()
        print("up: stopped " + ", ".join(f"{n} ({c})" for n, c in codes.items()), flush=True)


def service_env(args: argparse.Namespace) -> dict[str, str]:
    env = {}
    for name in ("clock", "scenario", "seed"):
        value = getattr(args, name, None)
        if value is not None:
            env[f"MICRON_{name.upper()}"] = str(value)
    return env


def register(sub: argparse._SubParsersAction) -> None:
    u = sub.add_parser("up", help=cmd_up.__doc__)
    add_connection_flags(u)
    u.add_argument("--no-router", action="store_true", help="use a router that is already running")
    u.add_argument("--check", action="store_true", help="show every service alive, then stop")
    u.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for heartbeats")
    u.add_argument("--clock", choices=("realtime", "accelerated"), default=None)
    u.add_argument("--scenario", default=None)
    u.add_argument("--seed", type=int, default=None)
    u.add_argument("--log-dir", default=None, type=Path)
    u.add_argument("--ros2", action="store_true", help="also the ros2 service: the rig as ROS 2 topics (rmw_zenoh)")
    u.set_defaults(func=cmd_up)
