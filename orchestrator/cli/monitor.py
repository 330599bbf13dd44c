"""`micron monitor`: registered here, imported only when run (the CLI stays quick to start)."""
from __future__ import annotations

import argparse
import os
import sys
from orchestrator.cli.flags import add_connection_flags


def cmd_monitor(args: argparse.Namespace) -> int:
    """Live view: services' health, phase, burns, target, beam error, d_tip, refusals (q quits)."""
    from services.monitor.node import run

    code = run(args)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # zenoh's runtime threads must not keep the process alive (as cmd_router)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help=cmd_monitor.__doc__)
    add_connection_flags(p, ns=True)
    p.add_argument("--refresh-hz", type=float, default=4.0)
    p.add_argument("--seconds", type=float, default=0.0, help="quit after this long (0: until q or Ctrl-C)")
    p.set_defaults(func=cmd_monitor)
