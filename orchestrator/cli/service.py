"""`micron service NAME`: one service of the graph (configs/services.yaml) in the foreground."""
from __future__ import annotations

import argparse
import os
import sys

from protocol import graph


def cmd_service(args: argparse.Namespace) -> int:
    """Run one declared service in this process (what compose and the launcher call)."""
    from services.device.node import hosts_controller
    from services.zconfig import CredentialError

    decl = graph.find(args.name)
    try:
        if args.name == "hardware_sim" and hosts_controller():
            # the one process that runs two services' nodes: composed here, above both (the launcher
            # then starts no controller process)
            from services.controller.node import hosted
            code = decl.main()(args.rest, hosted_controller=hosted)
        else:
            code = decl.main()(args.rest)
    except CredentialError as exc:   # one line a person can act on, not a traceback
        print(f"micron service {args.name}: {exc}", file=sys.stderr)
        code = 2
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code or 0)  # zenoh's runtime threads must not keep the process alive


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("service", help=cmd_service.__doc__)
    s.add_argument("name")
    s.add_argument("rest", nargs=argparse.REMAINDER)
    s.set_defaults(func=cmd_service)
