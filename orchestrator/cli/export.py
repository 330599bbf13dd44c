"""`micron export --foxglove|--ros2 IN.mcap OUT.mcap`: a recording as Foxglove or ROS 2 tools read it."""
from __future__ import annotations

import argparse
import sys


def cmd_export(args: argparse.Namespace) -> int:
    """Transcode a recording: for Foxglove (JSON + JSON schema, CompressedImage, the 3D scene) or as a ROS 2 bag (CDR)."""
    from services.recorder.reading import NotMcap

    from orchestrator.cli.progress import Progress
    try:
        with Progress(sys.stderr) as progress:
            def on_progress(done: int, total: int) -> None:
                progress.update("export", "export      messages read", done, total, "messages")

            if args.ros2:
                from services.export.ros2_mcap import export_ros2
                stats = export_ros2(args.input, args.output, jpeg_quality=args.jpeg_quality,
                                    compression=args.compression, pose_hz=args.pose_hz, on_progress=on_progress)
            else:
                from services.export.foxglove_mcap import export_foxglove
                stats = export_foxglove(args.input, args.output, jpeg_quality=args.jpeg_quality,
                                        compression=args.compression, on_progress=on_progress)
        if args.ros2:
            print(f"export: wrote {args.output}: {stats.messages} ROS 2 messages on {len(stats.topics)} topics")
            for topic, n in sorted(stats.topics.items()):
                print(f"  {topic:45s} {stats.types[topic]:38s} {n}")
        else:
            print(f"export: wrote {args.output}: {stats.messages} messages ({stats.images} images) "
                  f"on {len(stats.channels)} channels")
    except FileNotFoundError as exc:
        print(f"export: no such file {exc.filename or args.input}", file=sys.stderr)
        return 2
    except (NotMcap, ValueError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 2
    for topic, n in sorted(stats.skipped.items()):
        print(f"export: left out {n} on {topic}: {stats.reasons[topic]}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help=cmd_export.__doc__)
    fmt = p.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--foxglove", action="store_true",
                     help="JSON/jsonschema channels, foxglove.CompressedImage and the 3D scene")
    fmt.add_argument("--ros2", action="store_true",
                     help="a ROS 2 bag: MCAP, ros2 profile, CDR (TF, PoseStamped, images, CameraInfo, markers)")
    p.add_argument("input", help="a recording (micron service recorder's MCAP)")
    p.add_argument("output", help="the MCAP file to write")
    p.add_argument("--jpeg-quality", type=int, default=90, help="for raw camera frames (1-100)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.add_argument("--pose-hz", type=float, default=0.0,
                   help="--ros2: decimate the 1 kHz ASAP poses and TF to this rate (0: every sample)")
    p.set_defaults(func=cmd_export)
