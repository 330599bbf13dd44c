"""What security costs the lockstep: put-and-wait-for-answer round trips through a real router,
unsecured against secured (usernames + access control on loopback TCP, the same over mutual TLS, and
that with the router counting refusals); and what it costs a whole session.

    python -m orchestrator.bench.security_bench [--rounds 10] [--trips 1000] [--modes off,acl+tls]
    python -m orchestrator.bench.security_bench --sessions 10 [--scenario handheld]

Round trips: the device's identity puts `device/asap/pose` (200 B); a second process, the
controller's identity, answers each with `device/cmd/goal`; the device waits for the answer before
the next put, as the lockstep does. Each round starts a fresh router, responder and client per
mode, all at once, and alternates blocks of `--block` trips between the modes, so that a machine
shared with others loads every mode alike. Printed: the median over all trips per mode, and per
round the ratio of each mode's median to that round's `off` (median, spread and worst over the
rounds).

Sessions: `micron session --scenario handheld --threshold-um 100` (what `make run` runs) in pairs,
MICRON_SECURITY=off against the default (passwords and access control on), the order alternating
(off/on, on/off, ...). Per pair: the wall times and their ratio, the burns and mean error of each
(the lockstep makes a seed's session the same in both), and the device's mean lockstep wait per
round trip inside the session (its `lockstep_wait_s` / `lockstep_waits`, from the recording).
Sessions use MICRON_ZENOH_CONNECT (default the local endpoint) and write into --out.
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


class Rig:
    """A router in one mode, the controller's responder and the device's client: `trip()` is one
    put-and-wait-for-the-answer, in microseconds."""

    def __init__(self, mode: str):
        from services import zconfig
        proto, security, audit = MODES[mode]
        self.mode = mode
        port = _free_port()
        endpoint = f"{proto}/127.0.0.1:{port}"
        env = _env(security, audit)
        self.router = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "router", "--listen", endpoint],
                                       env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.responder = None
        self.session = None
        try:
            if not _wait_port(port, 30):
                raise RuntimeError(f"{mode}: the router did not listen")
            self.responder = subprocess.Popen(
                [sys.executable, "-m", "orchestrator.bench.security_bench", "--respond", endpoint],
                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert self.responder.stdout.readline().strip() == "ready"
            old = os.environ.get("MICRON_SECURITY")
            os.environ["MICRON_SECURITY"] = security
            try:
                self.session = zconfig.open_client(endpoint, "device")
            finally:
                os.environ["MICRON_SECURITY"] = old or "on"
            self.got = threading.Event()
            self.sub = self.session.declare_subscriber(K.key("device/cmd/goal"), lambda _: self.got.set())
            self.pub = self.session.declare_publisher(K.key("device/asap/pose"))
        except BaseException:
            self.close()
            raise

    def cpu_s(self) -> tuple[float, float]:
        """CPU seconds (user + system) the router and the responder have used so far: what a mode
        costs, less sensitive than latency to how others load the machine."""
        out = []
        for proc in (self.router, self.responder):
            ns = 0
            for task in os.listdir(f"/proc/{proc.pid}/task"):   # every thread's time on a CPU, in ns
                try:
                    with open(f"/proc/{proc.pid}/task/{task}/schedstat") as f:
                        ns += int(f.read().split()[0])
                except OSError:   # a thread that ended meanwhile
                    continue
            out.append(ns / 1e9)
        return out[0], out[1]

    def trip(self) -> float:
        self.got.clear()
        t0 = time.perf_counter_ns()
        self.pub.put(PAYLOAD)
        if not self.got.wait(2.0):
            raise RuntimeError(f"{self.mode}: no answer")
        return (time.perf_counter_ns() - t0) / 1e3

    def close(self) -> None:
        if self.session is not None:
            self.sub.undeclare()
            self.pub.undeclare()
            self.session.close()
        if self.responder is not None:
            self.responder.stdin.close()
            self.responder.wait(timeout=10)
        self.router.terminate()
        self.router.wait(timeout=10)


def run_round(modes: list[str], trips: int, block: int) -> dict[str, list[float]]:
    """Every mode's rig up at once; blocks of `block` trips alternate between the modes (the order
    reversed every block), so that whatever else loads the machine loads every mode alike."""
    rigs = []
    try:
        for mode in modes:
            rigs.append(Rig(mode))
        time.sleep(0.5)    # declarations settle
        for rig in rigs:   # warm-up
            for _ in range(100):
                rig.trip()
        out: dict[str, list[float]] = {m: [] for m in modes}
        cpu0 = {rig.mode: rig.cpu_s() for rig in rigs}
        for b in range((trips + block - 1) // block):
            for rig in (rigs if b % 2 == 0 else rigs[::-1]):
                out[rig.mode] += [rig.trip() for _ in range(block)]
        cpu = {}
        for rig in rigs:
            r1, q1 = rig.cpu_s()
            r0, q0 = cpu0[rig.mode]
            cpu[rig.mode] = ((r1 - r0) / len(out[rig.mode]) * 1e6, (q1 - q0) / len(out[rig.mode]) * 1e6)
        return out, cpu
    finally:
        for rig in rigs:
            rig.close()


def spread(ratios: list[float]) -> str:
    """median [min-max] of per-round ratios"""
    return f"{statistics.median(ratios):.2f}x [{min(ratios):.2f}-{max(ratios):.2f}]"


def round_trips(rounds: int, trips: int, modes: list[str], block: int) -> dict:
    lat: dict[str, list[float]] = {m: [] for m in modes}
    ratios: dict[str, list[float]] = {m: [] for m in modes}
    cpu_us: dict[str, list[float]] = {m: [] for m in modes}
    cpu_router_us: dict[str, list[float]] = {m: [] for m in modes}
    for r in range(rounds):
        got, cpu = run_round(modes if r % 2 == 0 else modes[::-1], trips, block)
        med = {}
        for mode in modes:
            lat[mode] += got[mode]
            med[mode] = statistics.median(got[mode])
            cpu_us[mode].append(sum(cpu[mode]))
            cpu_router_us[mode].append(cpu[mode][0])
        for mode in modes:
            ratios[mode].append(med[mode] / med["off"])
        print(f"round {r + 1}: " + "  ".join(f"{m} {med[m]:.0f} us ({ratios[m][-1]:.2f}x, cpu router {cpu[m][0]:.0f} "
                                              f"responder {cpu[m][1]:.0f} us)"
                                             for m in modes) + f"  load {os.getloadavg()[0]:.0f}", flush=True)
    base = statistics.median(lat["off"])
    print(f"lockstep round trip through a router, {rounds} rounds x {trips} trips per mode (us)")
    print(f"{'mode':<14}{'median':>9}{'p90':>9}{'p99':>9}{'vs off':>9}   per round vs off: median [min-max]"
          f"   CPU per trip (us): router+responder, vs off; router alone")
    cpu_base = statistics.median(cpu_us["off"])
    for mode, xs in lat.items():
        q = statistics.quantiles(xs, n=100)
        c = statistics.median(cpu_us[mode])
        print(f"{mode:<14}{statistics.median(xs):>9.0f}{q[89]:>9.0f}{q[98]:>9.0f}{statistics.median(xs) / base:>8.2f}x"
              f"   {spread(ratios[mode])}   {c:.0f} ({c / cpu_base:.2f}x); {statistics.median(cpu_router_us[mode]):.0f}")
    return {"median_us": {m: statistics.median(xs) for m, xs in lat.items()}, "round_ratios": ratios,
            "cpu_us_per_trip": cpu_us, "router_cpu_us_per_trip": cpu_router_us}


def one_session(security: str, out: str, scenario: str, seed: int) -> dict:
    import json
    import protocol
    from protocol import messages as m
    from services.recorder import reading
    env = dict(os.environ, MICRON_SECURITY=security)
    argv = [sys.executable, "-m", "orchestrator.cli", "session", "--scenario", scenario, "--threshold-um", "100",
            "--seed", str(seed), "--out", out, "--quiet"]
    t0 = time.monotonic()
    proc = subprocess.run(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall_s = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"session ({security}) failed: {proc.stdout[-2000:]}")
    summary = json.loads(open(os.path.join(out, "result.json")).read())["summary"]
    dev = {}   # the device's last counters in the recording
    for rec in reading.messages(os.path.join(out, "session.mcap"), topics=lambda t: t.endswith("hardware_sim/status"),
                                log_time_order=False):
        try:
            dev = protocol.decode(rec.data, m.ServiceStatus, rec.topic).stats
        except protocol.DecodeError:
            continue
    waits, wait_s = dev.get("lockstep_waits", 0), dev.get("lockstep_wait_s", 0.0)
    return {"security": security, "wall_s": wall_s, "burnt": summary["burnt"], "planned": summary["planned"],
            "mean_um": summary["mean_um"], "lockstep_wait_us": wait_s / waits * 1e6 if waits else None,
            "load": os.getloadavg()[0]}


def sessions(pairs: int, out: str, scenario: str, seed: int) -> dict:
    rows = []
    for i in range(pairs):
        order = ("off", "on") if i % 2 == 0 else ("on", "off")
        got = {sec: one_session(sec, os.path.join(out, f"pair{i + 1}-{sec}"), scenario, seed) for sec in order}
        off, on = got["off"], got["on"]
        row = {"pair": i + 1, "first": order[0], "off": off, "on": on, "wall_ratio": on["wall_s"] / off["wall_s"],
               "lockstep_ratio": (on["lockstep_wait_us"] / off["lockstep_wait_us"]
                                  if on["lockstep_wait_us"] and off["lockstep_wait_us"] else None)}
        rows.append(row)
        lr = f"{row['lockstep_ratio']:.2f}x" if row["lockstep_ratio"] else "-"
        print(f"pair {i + 1} ({order[0]} first): wall off {off['wall_s']:.1f} s on {on['wall_s']:.1f} s "
              f"({row['wall_ratio']:.2f}x); lockstep wait off {off['lockstep_wait_us'] or 0:.0f} us "
              f"on {on['lockstep_wait_us'] or 0:.0f} us ({lr}); burnt {off['burnt']}/{off['planned']} "
              f"{on['burnt']}/{on['planned']}, mean {off['mean_um']:.2f} / {on['mean_um']:.2f} um; "
              f"load {off['load']:.0f}/{on['load']:.0f}", flush=True)
    walls = [r["wall_ratio"] for r in rows]
    locks = [r["lockstep_ratio"] for r in rows if r["lockstep_ratio"]]
    print(f"{pairs} pairs: wall on/off {spread(walls)}, sum {sum(r['on']['wall_s'] for r in rows):.0f} s / "
          f"{sum(r['off']['wall_s'] for r in rows):.0f} s"
          + (f"; lockstep wait on/off {spread(locks)}" if locks else ""))
    return {"pairs": rows}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--trips", type=int, default=1000)
    p.add_argument("--block", type=int, default=20, help="trips in a row on one mode before the next")
    p.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)} (off always)")
    p.add_argument("--sessions", type=int, default=0, help="instead: this many pairs of whole sessions, off and on")
    p.add_argument("--scenario", default="handheld")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="runs/security-bench")
    p.add_argument("--json", default=None, help="also write the figures here")
    p.add_argument("--respond", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.respond:
        return respond(args.respond)
    from services.security import credentials
    credentials.ensure()
    if args.sessions:
        res = sessions(args.sessions, args.out, args.scenario, args.seed)
    else:
        modes = ["off"] + [m for m in args.modes.split(",") if m and m != "off"]
        unknown = [m for m in modes if m not in MODES]
        if unknown:
            p.error(f"unknown mode(s) {', '.join(unknown)}: one of {', '.join(MODES)}")
        res = round_trips(args.rounds, args.trips, modes, args.block)
    if args.json:
        import json
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
