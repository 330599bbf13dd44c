"""`micron session`: bring up the service set (or use a running one), run one session, print the row."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime
from pathlib import Path

import zenoh

import protocol
from orchestrator import table1
from orchestrator.cli import preflight
from orchestrator.cli import runs as runs_cli
from orchestrator.cli.launcher import Launcher
from orchestrator.cli.progress import Progress
from orchestrator.cli.session_view import SessionView
from orchestrator.cli.watch import collect_heartbeats, wait_for_services
from protocol import keys as K
from protocol import messages as m
from services import zconfig
from orchestrator.cli.flags import add_connection_flags

IDLE_PHASES = ("idle", "done", "aborted")
SERVICES_TIMEOUT_S = 300.0  # wall seconds for every live process's first heartbeat (one that exits fails at once)
STATE_WAIT_S = 1.5   # the orchestrator publishes its state at least every 0.5 s


class SessionRun:
    """Send `start`, follow `session/state`, return the phase it ended in ("done", "aborted",
    "timeout", or "busy" when the service set is running another session: nothing was started)."""

    def __init__(self, endpoint: str | None, quiet: bool = False, view=None):
        self.endpoint, self.quiet, self.view = endpoint, quiet, view   # view: a SessionView or None
        self.state: m.SessionState | None = None
        self.last_line = ""
        self.out_dir = ""    # ours, once start is sent: only our session's progress is printed
        self.orchestrator_lost = False   # its liveliness token went away (the process or its link died)

    def on_state(self, sample) -> None:
        try:
            st = protocol.decode(sample.payload.to_bytes(), m.SessionState, str(sample.key_expr))
        except protocol.DecodeError:
            return
        self.state = st
        if not self.out_dir or st.out_dir != self.out_dir:
            return
        if self.view is not None:
            self.view.on_state(st)

    def on_progress(self, sample) -> None:
        try:
            p = protocol.decode(sample.payload.to_bytes(), m.SessionProgress, str(sample.key_expr))
        except protocol.DecodeError:
            return
        if self.view is not None and self.out_dir and p.out_dir == self.out_dir:
            self.view.on_progress(p)

    def run(self, cmd: m.SessionCommand, timeout_s: float) -> str:
        with zconfig.open_client(self.endpoint) as s:
            sub = s.declare_subscriber(K.key("session/state"), self.on_state)
            alive = s.liveliness().declare_subscriber(
                K.key("alive/orchestrator"),
                lambda x: setattr(self, "orchestrator_lost", x.kind == zenoh.SampleKind.DELETE), history=True)
            sub_progress = s.declare_subscriber(K.key("session/progress"), self.on_progress)
            try:
                # Another client's session running here: say so instead of following it (and, on
                # a timeout, aborting it).
                wait_until = time.monotonic() + STATE_WAIT_S
                while self.state is None and time.monotonic() < wait_until:
                    time.sleep(0.05)
                if self.state is not None and self.state.phase not in IDLE_PHASES:
                    return "busy"
                self.out_dir = cmd.out_dir
                s.put(K.key("session/cmd"), cmd.encode())
                deadline = time.monotonic() + timeout_s
                seen_running = False
                while time.monotonic() < deadline:
                    st = self.state
                    if st is not None and st.out_dir == cmd.out_dir:
                        if st.phase not in IDLE_PHASES:
                            seen_running = True
                        if seen_running and st.phase in ("done", "aborted"):
                            return st.phase
                    if seen_running and self.orchestrator_lost:
                        return "orchestrator_lost"
                    elif (st is not None and not seen_running and st.phase not in IDLE_PHASES
                          and st.detail.startswith("start refused")):
                        return "busy"   # another client's start got there first
                    time.sleep(0.05)
                if seen_running:   # only our own session is aborted
                    s.put(K.key("session/cmd"), m.SessionCommand(
                        command="abort", scenario="", threshold_um=0.0, rate_hz=0.0, seed=0, pattern="",
                        out_dir=cmd.out_dir, request_id=cmd.request_id, until="").encode())
                return "timeout"
            finally:
                sub.undeclare()
                alive.undeclare()
                sub_progress.undeclare()


def running_orchestrator(endpoint: str) -> bool:
    """Is a service set already up on this endpoint (then the session uses it)?"""
    from orchestrator.cli.launcher import endpoint_port, wait_port
    if not wait_port(*endpoint_port(endpoint), timeout_s=0.3):
        return False
    return "orchestrator" in collect_heartbeats(endpoint, seconds=1.5, until={"orchestrator"})


def bad_args(args: argparse.Namespace) -> str | None:
    """What is wrong with the session's parameters, in one line, or None: checked before anything starts."""
    problem = m.start_problem(args.scenario, float(args.threshold_um), float(args.rate_hz), int(args.seed))
    if problem:
        return f"--{problem[0].replace('_', '-')}: {problem[1]}"
    if args.pattern:
        from orchestrator import patterns
        try:
            patterns.load_targets(args.pattern)
        except patterns.PatternFileError as exc:
            return f"--pattern: {exc}"
    if not args.timeout > 0:
        return f"--timeout: {args.timeout} is not > 0"
    return None


def wait_for_start(launcher: Launcher, endpoint: str, view) -> tuple[list[str], str]:
    """Wait for every process's first heartbeat, patiently while they live (a loaded machine imports
    slowly), at once when one exits. ([], "") when all are up, else (the missing, why)."""
    names = launcher.names()
    heard: set[str] = set()
    deadline = time.monotonic() + SERVICES_TIMEOUT_S

    def on_beat(now: set[str]) -> None:
        heard.update(now & set(names))
        view.services(len(heard), len(names))

    while time.monotonic() < deadline:
        on_beat(set(wait_for_services(sorted(set(names) - heard), endpoint, timeout_s=3.0, on_beat=on_beat)))
        if heard >= set(names):
            return [], ""
        dead = {n: c for n, c in launcher.dead().items() if n not in heard}
        if dead:
            name, code = next(iter(dead.items()))
            log = launcher.log_dir / f"{name}.log" if launcher.log_dir else None
            last = (log.read_text(errors="replace").strip().splitlines() or [""])[-1][:200] if log and log.exists() else ""
            return sorted(set(names) - heard), (f"{name} exited with code {code} before its first heartbeat"
                                                 + (f": {last}" if last else ""))
    missing = sorted(set(names) - heard)
    return missing, (f"no heartbeat from {', '.join(missing)} within {SERVICES_TIMEOUT_S:.0f} s; "
                     "a loaded machine starts slower: try again, or `micron up --check` to see which fails")


def start_router(launcher: Launcher, endpoint: str, out: Path) -> None:
    """Start the router (or use a bare one already there) and the services; a port another program
    holds, or a router that does not come up, is a `UserError` saying what to do."""
    from orchestrator.cli.launcher import endpoint_port
    host, port = endpoint_port(endpoint)
    router = True
    if preflight.port_in_use(host, port):
        try:     # a Zenoh router with no service set: ours join it
            zconfig.open_client(endpoint).close()
            router = False
        except Exception:
            raise preflight.UserError(
                f"port {port} is in use by a program that is not a Zenoh router, so the rig cannot start "
                f"there: free it, or choose another port with MICRON_ZENOH_CONNECT=tcp/{host}:PORT and "
                f"MICRON_ZENOH_LISTEN=tcp/{host}:PORT") from None
    try:
        launcher.start(router=router, timeout_s=preflight.ROUTER_START_S)
    except RuntimeError:
        log = out / "logs" / "router.log"
        tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
        raise preflight.UserError(
            f"the Zenoh router did not listen on {endpoint} within {preflight.ROUTER_START_S:.0f} s"
            + (f" ({tail[0][:160]})" if tail else "") + f"; its log: {log}") from None


def run_session(args: argparse.Namespace, watch=None) -> tuple[int, dict | None]:
    """`watch`: a context (scoring's TruthWatch) that needs the router up; it is entered once it is."""
    problem = bad_args(args)
    if problem:
        print(f"session: {problem}", file=sys.stderr)
        return 2, None
    out = Path(args.out) if args.out else Path("runs") / datetime.now().strftime(
        f"%Y%m%d-%H%M%S-{args.scenario}-s{args.seed}")
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    args.out_resolved = str(out)
    endpoint = args.endpoint
    launcher = None
    missing: list[str] = []
    view = getattr(args, "view", None) or SessionView(Progress(mode="off" if args.quiet else None))
    with view:
        if not running_orchestrator(endpoint):
            launcher = Launcher(endpoint=endpoint, log_dir=out / "logs",
                                env={"MICRON_CLOCK": "realtime" if args.realtime else "accelerated",
                                     "MICRON_SCENARIO": args.scenario, "MICRON_SEED": str(args.seed),
                                     # its own set, accelerated: the router enforces; counting would slow the lockstep
                                     "MICRON_ROUTER_AUDIT": os.environ.get("MICRON_ROUTER_AUDIT", "0")})
            for warning in preflight.monitor_ports():
                view.print(f"session: {warning}")
            start_router(launcher, endpoint, out)
            names = launcher.names()
            view.services(0, len(names))
            missing, why = wait_for_start(launcher, endpoint, view)
            if missing:
                launcher.stop()
        if not missing:
            try:
                if watch is not None:
                    watch.endpoint = endpoint
                    watch.__enter__()
                cmd = m.SessionCommand(command="start", scenario=args.scenario, threshold_um=float(args.threshold_um),
                                       rate_hz=float(args.rate_hz), seed=int(args.seed),
                                       pattern=str(Path(args.pattern).resolve()) if args.pattern else "",
                                       out_dir=str(out), request_id=time.time_ns() & ((1 << 62) - 1), until=getattr(args, "until", ""),
                                       fidelity=fidelity_spec(args), algorithm=getattr(args, "algorithm", "micron"),
                                       calibration=getattr(args, "calibration", None) or "")
                t0 = time.monotonic()
                run = SessionRun(endpoint, quiet=args.quiet, view=view)
                phase = run.run(cmd, args.timeout)
                wall = time.monotonic() - t0
            finally:
                if watch is not None and hasattr(watch, "session"):
                    watch.__exit__(None, None, None)
                if launcher is not None:
                    launcher.stop()
    if missing:
        print(f"session: {why} (their logs: {out / 'logs'})", file=sys.stderr)
        return 2, None
    if phase == "busy":
        st = run.state
        print(f"session: the service set at {endpoint} is running another session (phase {st.phase}, "
              f"{st.out_dir}); nothing was started: wait for it to end, or abort it", file=sys.stderr)
        return 2, None
    result_path = out / "result.json"
    if phase == "orchestrator_lost":
        # its link may be what died, not the process: give it the time to write its own result
        deadline = time.monotonic() + 3.0
        while not result_path.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
    if phase == "orchestrator_lost" and not result_path.exists():
        # nobody else can say it: the session ended with its orchestrator (the device disarmed on its
        # own when the permit lapsed)
        st = run.state
        result_path.write_text(json.dumps({
            "status": "aborted", "aborted": "the orchestrator is gone (its liveliness token was withdrawn)",
            "scenario": args.scenario, "seed": args.seed, "threshold_um": args.threshold_um, "rate_hz": args.rate_hz,
            "last_state": {"phase": st.phase, "planned": st.planned, "burnt": st.burnt} if st else None,
            "summary": {}}, indent=2))
    if phase == "orchestrator_lost":
        phase = "aborted"
    result = json.loads(result_path.read_text()) if result_path.exists() else None
    if result is not None:
        result.setdefault("wall_s", wall)
        result["wall_s"] = wall
        result_path.write_text(json.dumps(result, indent=2))
    if getattr(args, "until", "") and phase == "done":
        return 0, result
    if phase != "done" or result is None:
        why = (result or {}).get("aborted", phase)
        print(f"session: {phase}: {why} (see {out})", file=sys.stderr)
        return 1, result
    print(table1.format_row(result))
    print(f"session: wrote {result_path} ({wall:.1f} s wall)")
    if not args.quiet:
        runs_cli.after_session(out, result)
    return 0, result


def cmd_session(args: argparse.Namespace) -> int:
    code, _ = run_session(args)
    return code


# The realistic rig since a default-config `make run` burns every target on it (docs/fidelity.md);
# MICRON_FIDELITY=ideal for the software's own model (the test suite's default: tests/conftest.py)
def default_fidelity() -> str:
    return os.environ.get("MICRON_FIDELITY") or "realistic"


def fidelity_spec(args: argparse.Namespace) -> str:
    """`--fidelity` with `--without` effects: `realistic`, `ideal` or `realistic-<effect>-...`."""
    spec = "-".join([getattr(args, "fidelity", None) or default_fidelity(), *(getattr(args, "without", None) or [])])
    from hardware_sim.fidelity import parse_fidelity   # the profile and effect names only
    parse_fidelity(spec)
    return spec


def _effects() -> tuple[str, ...]:
    from hardware_sim.fidelity import EFFECTS
    return EFFECTS


def add_session_args(p: argparse.ArgumentParser, algorithms: tuple[str, ...] = m.ALGORITHMS,
                     default_algorithm: str = "micron") -> None:
    p.add_argument("--algorithm", choices=algorithms, default=default_algorithm,
                   help="the pipeline: micron (this project's) or paper (the paper's section II as written: "
                        "fixed-z DLT and eqs. 1-4's fit, stereo beam spots + RANSAC, each target approached on eq. 12, then eq. 13 from the tip with eq. 15 "
                        f"at kz = 1, a Kalman filter on vision alone; docs/paper-baseline.md); default {default_algorithm}; "
                        "recorded in result.json and calibration.json and printed in the row")
    p.add_argument("--fidelity", choices=("realistic", "ideal"), default=default_fidelity(),
                   help="the simulated rig: realistic (hidden geometry, motors, latency, optics) or ideal "
                        f"(the software's own model); default {default_fidelity()} (MICRON_FIDELITY); recorded in result.json")
    p.add_argument("--without", nargs="*", default=[], choices=_effects(), metavar="EFFECT",
                   help="effects of the realistic rig switched off (the error budget): " + ", ".join(_effects()))
    p.add_argument("--scenario", choices=("clamped", "handheld", "manual", "phantom"), default="clamped")
    p.add_argument("--threshold-um", type=float, default=100.0)
    p.add_argument("--rate-hz", type=float, default=1.0, help="manual firing rate")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--realtime", action="store_true", help="pace the simulator to the wall clock")
    p.add_argument("--pattern", default=None, help="targets file (JSON or CSV, surface mm)")
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-<scenario>-s<seed>)")
    add_connection_flags(p)
    p.add_argument("--timeout", type=float, default=1800.0, help="wall seconds before the session is aborted")
    p.add_argument("--quiet", action="store_true")


def calibration_file(value: str) -> str:
    """--calibration: a calibration.json, or a run folder holding one; the absolute path."""
    path = Path(value).expanduser()
    if path.is_dir():
        path = path / "calibration.json"
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{value}: no calibration.json there")
    return str(path.resolve())


def register(sub) -> None:
    p = sub.add_parser("session", help="run one session: calibrate, reconstruct, plan, treat, report")
    add_session_args(p)
    p.add_argument("--calibration", type=calibration_file, default=None, metavar="PATH",
                   help="use this saved calibration (a calibration.json, or the run folder of a session or of "
                        "`micron calibrate`) instead of the calibration scan; only while the cameras and the "
                        "tool are as they were when it was made (in the simulator: the same scenario, seed "
                        "and fidelity)")
    p.set_defaults(func=cmd_session)
