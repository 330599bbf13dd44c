"""`micron export --foxglove IN.mcap OUT.mcap`: a recording as Foxglove reads it."""
from __future__ import annotations

import argparse
import sys


def cmd_export(args: argparse.Namespace) -> int:
    """Transcode a recording: msgpack channels into JSON + JSON schema, cameras into CompressedImage."""
    from services.export.foxglove_mcap import export_foxglove
    from services.recorder.reading import NotMcap

    try:
        stats = export_foxglove(args.input, args.output, jpeg_quality=args.jpeg_quality,
                                compression=args.compression)
    except FileNotFoundError as exc:
        print(f"export: no such file {exc.filename or args.input}", file=sys.stderr)
        return 2
    except (NotMcap, ValueError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 2
    print(f"export: wrote {args.output}: {stats.messages} messages ({stats.images} images) "
          f"on {len(stats.channels)} channels")
    for topic, n in sorted(stats.skipped.items()):
        print(f"export: left out {n} on {topic}: {stats.reasons[topic]}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help=cmd_export.__doc__)
    p.add_argument("--foxglove", action="store_true", required=True,
                   help="JSON/jsonschema channels and foxglove.CompressedImage (the only format so far)")
    p.add_argument("input", help="a recording (micron service recorder's MCAP)")
    p.add_argument("output", help="the MCAP file to write")
    p.add_argument("--jpeg-quality", type=int, default=90, help="for raw camera frames (1-100)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.set_defaults(func=cmd_export)
