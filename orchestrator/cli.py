"""`micron`: one command, one thin verb per job; each verb parses, then calls a core."""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from orchestrator import services as svc


def _logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", datefmt="%H:%M:%S")


# ---------------------------------------------------------------- router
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


# ---------------------------------------------------------------- service
def cmd_service(args: argparse.Namespace) -> int:
    """Run one declared service in this process (what compose and the launcher call)."""
    decl = svc.find(args.name)
    code = decl.main()(args.rest)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code or 0)  # see cmd_router


# ---------------------------------------------------------------- up / status
def cmd_up(args: argparse.Namespace) -> int:
    """Start the router and every service; Ctrl-C or SIGTERM stops them all."""
    from orchestrator.launcher import Launcher
    from orchestrator.watch import wait_for_services, print_status

    launcher = Launcher(endpoint=args.endpoint, env=_service_env(args), log_dir=args.log_dir,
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


def cmd_status(args: argparse.Namespace) -> int:
    """List each live service with pid, version and uptime from its heartbeat."""
    from orchestrator.watch import collect_heartbeats, print_status

    beats = collect_heartbeats(endpoint=args.endpoint, seconds=args.seconds)
    _, services = svc.load()
    print_status(beats, [s.name for s in services if not s.optional or s.name in beats])
    return 0 if beats else 1


def _service_env(args: argparse.Namespace) -> dict[str, str]:
    env = {}
    for name in ("clock", "scenario", "seed"):
        value = getattr(args, name, None)
        if value is not None:
            env[f"MICRON_{name.upper()}"] = str(value)
    return env


# ---------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="micron", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="verb", required=True)
    endpoint = os.environ.get("MICRON_ZENOH_CONNECT", "tcp/127.0.0.1:7447")

    r = sub.add_parser("router", help=cmd_router.__doc__)
    r.add_argument("--listen", default=None, help="endpoints, e.g. tcp/0.0.0.0:7447")
    r.set_defaults(func=cmd_router)

    s = sub.add_parser("service", help=cmd_service.__doc__)
    s.add_argument("name")
    s.add_argument("rest", nargs=argparse.REMAINDER)
    s.set_defaults(func=cmd_service)

    u = sub.add_parser("up", help=cmd_up.__doc__)
    u.add_argument("--endpoint", default=endpoint)
    u.add_argument("--no-router", action="store_true", help="use a router that is already running")
    u.add_argument("--check", action="store_true", help="show every service alive, then stop")
    u.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for heartbeats")
    u.add_argument("--clock", choices=("realtime", "accelerated"), default=None)
    u.add_argument("--scenario", default=None)
    u.add_argument("--seed", type=int, default=None)
    u.add_argument("--log-dir", default=None, type=lambda x: __import__("pathlib").Path(x))
    u.add_argument("--ros2", action="store_true", help="also the ros2 service: the rig as ROS 2 topics (rmw_zenoh)")
    u.set_defaults(func=cmd_up)

    st = sub.add_parser("status", help=cmd_status.__doc__)
    st.add_argument("--endpoint", default=endpoint)
    st.add_argument("--seconds", type=float, default=1.5)
    st.set_defaults(func=cmd_status)

    for extra in _extra_verbs():
        extra(sub)
    return p


def _extra_verbs():
    """Verbs that live beside their cores (session, calibrate, sim, inspect, replay, ...)."""
    from orchestrator import verbs
    return verbs.REGISTER


def main(argv: list[str] | None = None) -> int:
    from orchestrator.preflight import explain

    args = build_parser().parse_args(argv)
    _logging(args.verbose)
    try:
        return args.func(args) or 0
    except Exception as exc:   # a set-up problem gets one line with its fix; a bug keeps its traceback
        why = explain(exc)
        if why is None or args.verbose:
            raise
        print(f"micron {args.verb}: {why}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
