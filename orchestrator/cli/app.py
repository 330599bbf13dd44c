"""`micron`: one command, one thin verb per job; each verb parses, then calls a core."""
from __future__ import annotations

import argparse
import logging
import sys

from orchestrator.cli import (bench, calibrate, export, inspect, monitor, replay, reprocess, router, runs, service,
                              session, sim, status, up)

VERBS = (router, service, up, status, session, calibrate, bench, runs, sim, inspect, replay, reprocess, export,
         monitor)


def _logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", datefmt="%H:%M:%S")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="micron", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="verb", required=True)
    for verb in VERBS:
        verb.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from orchestrator.cli.preflight import explain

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
