"""`micron inspect`: a recording's keys, counts, rates and schemas (services.recorder.info)."""
from __future__ import annotations

import argparse
import sys


def cmd_inspect(args: argparse.Namespace) -> int:
    """Duration, start, end, size, and per key the count, rate and schema of a recording; exit 1 when a
    chunk fails its CRC (each named), 2 when the file cannot be read."""
    from services.recorder import info

    try:
        data = info.inspect_file(args.file)
    except FileNotFoundError:
        print(f"inspect: no such file {args.file}", file=sys.stderr)
        return 2
    except Exception as exc:  # not an MCAP file at all
        print(f"inspect: cannot read {args.file}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(info.format_json(data) if args.json else info.format_info(data))
    if data.corrupt_chunks:
        print(f"inspect: {args.file}: {len(data.corrupt_chunks)} corrupt chunk(s): "
              + "; ".join(data.corrupt_chunks), file=sys.stderr)
        return 1
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    i = sub.add_parser("inspect", help=cmd_inspect.__doc__)
    i.add_argument("file")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.set_defaults(func=cmd_inspect)
