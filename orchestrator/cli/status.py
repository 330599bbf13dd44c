"""`micron status`: each live service with pid, version and uptime, from its heartbeat."""
from __future__ import annotations

import argparse

from orchestrator.cli.flags import add_connection_flags
from protocol import graph


def cmd_status(args: argparse.Namespace) -> int:
    """List each live service with pid, version and uptime from its heartbeat."""
    from orchestrator.cli.watch import collect_heartbeats, print_status

    beats = collect_heartbeats(endpoint=args.endpoint, seconds=args.seconds)
    print_status(beats, [s.name for s in graph.services() if not s.optional or s.name in beats])
    return 0 if beats else 1


def register(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser("status", help=cmd_status.__doc__)
    add_connection_flags(st)
    st.add_argument("--seconds", type=float, default=1.5)
    st.set_defaults(func=cmd_status)
