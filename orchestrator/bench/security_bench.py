"""What security costs the lockstep: put-and-wait-for-answer round trips through a real router,
unsecured against secured (usernames + access control on loopback TCP, the same over mutual TLS, and
that with the router counting refusals).

    python -m orchestrator.bench.security_bench [--rounds 6] [--trips 1500]

The device's identity puts `device/asap/pose` (200 B); a second process, the controller's identity,
answers each with `device/cmd/goal`; the device waits for the answer before the next put, as the
lockstep does. Each round runs every mode once, in an order that alternates, on a fresh router, so
that a machine shared with others loads every mode alike; the figure is the median over all trips.
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time

from protocol import keys as K

MODES = {"off": ("tcp", "off", "0"), "acl": ("tcp", "on", "0"), "acl+tls": ("tls", "on", "0"),
         "acl+tls+audit": ("tls", "on", "1")}   # audit: the router counts refusals (router_log.py)
PAYLOAD = bytes(200)


def _env(security: str, audit: str) -> dict[str, str]:
    return dict(os.environ, MICRON_SECURITY=security, MICRON_ROUTER_AUDIT=audit)


def respond(endpoint: str) -> int:
    """The controller's side: answer every pose with a goal until stdin closes."""
    from services import zconfig
    s = zconfig.open_client(endpoint, "controller")
    pub = s.declare_publisher(K.key("device/cmd/goal"))
    sub = s.declare_subscriber(K.key("device/asap/pose"), lambda sample: pub.put(sample.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
    s.close()
    os._exit(0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def run_mode(mode: str, trips: int) -> list[float]:
    from services import zconfig
    proto, security, audit = MODES[mode]
    port = _free_port()
    endpoint = f"{proto}/127.0.0.1:{port}"
    env = _env(security, audit)
    router = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "router", "--listen", endpoint], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    responder = None
    try:
        if not _wait_port(port, 30):
            raise RuntimeError(f"{mode}: the router did not listen")
        responder = subprocess.Popen([sys.executable, "-m", "orchestrator.bench.security_bench", "--respond", endpoint],
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert responder.stdout.readline().strip() == "ready"
        old = os.environ.get("MICRON_SECURITY")
        os.environ["MICRON_SECURITY"] = security
        try:
            s = zconfig.open_client(endpoint, "device")
        finally:
            os.environ["MICRON_SECURITY"] = old or "on"
        got = threading.Event()
        sub = s.declare_subscriber(K.key("device/cmd/goal"), lambda _: got.set())
        pub = s.declare_publisher(K.key("device/asap/pose"))
        time.sleep(0.5)    # declarations settle
        out = []
        for i in range(trips + 100):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(PAYLOAD)
            if not got.wait(2.0):
                raise RuntimeError(f"{mode}: no answer to trip {i}")
            if i >= 100:   # warm-up
                out.append((time.perf_counter_ns() - t0) / 1e3)
        sub.undeclare()
        pub.undeclare()
        s.close()
        return out
    finally:
        if responder is not None:
            responder.stdin.close()
            responder.wait(timeout=10)
        router.terminate()
        router.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--trips", type=int, default=1500)
    p.add_argument("--respond", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.respond:
        return respond(args.respond)
    from services.security import credentials
    credentials.ensure()
    lat: dict[str, list[float]] = {m: [] for m in MODES}
    for r in range(args.rounds):
        for mode in (list(MODES) if r % 2 == 0 else list(MODES)[::-1]):
            lat[mode] += run_mode(mode, args.trips)
    base = statistics.median(lat["off"])
    print(f"lockstep round trip through a router, {args.rounds} rounds x {args.trips} trips per mode (us)")
    print(f"{'mode':<14}{'median':>9}{'p90':>9}{'p99':>9}{'vs off':>9}")
    for mode, xs in lat.items():
        q = statistics.quantiles(xs, n=100)
        print(f"{mode:<14}{statistics.median(xs):>9.0f}{q[89]:>9.0f}{q[98]:>9.0f}{statistics.median(xs) / base:>8.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
