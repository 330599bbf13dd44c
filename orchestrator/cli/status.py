"""`micron status`: each live service with pid, version and uptime, from its heartbeat; and what the
router refused (who tried to write or query what it may not), from `router/status`."""
from __future__ import annotations

import argparse
import sys
import time

from orchestrator.cli.flags import add_connection_flags
from protocol import graph


def router_refusals(endpoint: str, seconds: float) -> dict[str, int] | None:
    """The router's refusal counts ("identity message key" -> n), or None when it says nothing."""
    import protocol
    from protocol import keys as K
    from protocol import messages as m
    from services import zconfig

    got: list[m.ServiceStatus] = []

    def on(sample) -> None:
        try:
            got.append(protocol.decode(sample.payload.to_bytes(), m.ServiceStatus, str(sample.key_expr)))
        except protocol.DecodeError:
            pass

    with zconfig.open_client(endpoint) as s:
        sub = s.declare_subscriber(K.key("router/status"), on)
        deadline = time.monotonic() + seconds
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    if not got:
        return None
    return got[-1].rejected_by_key if got[-1].stats.get("audit", True) else {"audit": False}


def print_refusals(refused: dict[str, int] | None) -> None:
    if refused is None:
        print("router: no status heard (an older router, or not `micron router`)")
    elif refused.get("audit") is False:
        print("router: refusals enforced, not counted (start the router with MICRON_ROUTER_AUDIT=1 to count them)")
    elif not refused:
        print("router: refused nothing")
    else:
        print(f"router: refused {sum(refused.values())} messages (identity, message, key):")
        for what, n in sorted(refused.items(), key=lambda kv: -kv[1]):
            print(f"  {n:>8}  {what}")


def cmd_status(args: argparse.Namespace) -> int:
    """List each live service with pid, version and uptime from its heartbeat, and the router's refusals."""
    from orchestrator.cli.watch import collect_heartbeats, print_status
    from services.zconfig import CredentialError

    try:
        beats = collect_heartbeats(endpoint=args.endpoint, seconds=args.seconds)
        refused = router_refusals(args.endpoint, 1.5) if beats else None
    except CredentialError as exc:
        print(f"micron status: {exc}", file=sys.stderr)
        return 2
    print_status(beats, [s.name for s in graph.services() if not s.optional or s.name in beats])
    if beats:
        print_refusals(refused)
    return 0 if beats else 1


def register(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser("status", help=cmd_status.__doc__)
    add_connection_flags(st)
    st.add_argument("--seconds", type=float, default=1.5)
    st.set_defaults(func=cmd_status)
