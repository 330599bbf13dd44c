"""`micron reprocess`: a thin verb over orchestrator.bench.reprocess."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_reprocess(args: argparse.Namespace) -> int:
    """Re-run vision (and the tracker) on a recording's frames and compare with the recorded outputs."""
    from orchestrator.bench import reprocess as rp
    from orchestrator.bench.reprocess_report import format_report

    if args.max_frames is not None and args.max_frames < 1:
        print(f"reprocess: --max-frames must be >= 1, got {args.max_frames}", file=sys.stderr)
        return 2
    from orchestrator.cli.progress import Progress
    try:
        with Progress(sys.stderr) as progress:
            report = rp.reprocess(args.file, tracker=not args.no_tracker, tolerance_px=args.tolerance_px,
                                  max_frames=args.max_frames, on_progress=lambda done, total: progress.update(
                                      "reprocess", "reprocess   messages read", done, total, "messages"))
    except rp.BadRecording as exc:
        print(f"reprocess: {exc}", file=sys.stderr)
        return 2
    print(format_report(report), flush=True)
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report.as_dict(), indent=2))
    return 0 if report.passed else 1


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("reprocess", help=cmd_reprocess.__doc__,
                       description=cmd_reprocess.__doc__ + " Exit 0: every beam within the tolerance and "
                       "beam validity the same; 1: they differ; 2: the file cannot be reprocessed.")
    r.add_argument("file")
    r.add_argument("--no-tracker", action="store_true", help="re-run vision only")
    r.add_argument("--tolerance-px", type=float, default=None,
                   help="largest beam position change (either image) still counted the same (default 0.05; "
                        "0.1 for a recording made in the recorder's lossy video mode)")
    r.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="stop after N frame pairs (a long recording's first part); the report says so")
    r.add_argument("--json", default=None, metavar="OUT", help="also write the report as JSON to OUT")
    r.set_defaults(func=cmd_reprocess)
