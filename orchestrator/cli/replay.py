"""`micron replay`: republish a recording with its timing (services.recorder.player)."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from orchestrator.cli.flags import add_connection_flags


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a recording on Zenoh with its recorded timing (scaled by 1/rate), into its own namespace
    (`<recorded>-replay`) unless --ns or --live says otherwise; command keys never reach a live device."""
    from services import zconfig
    from services.recorder.keyexpr import KeyExprError
    from services.recorder.player import Player

    if not os.path.isfile(args.file):
        print(f"replay: no such file {args.file}", file=sys.stderr)
        return 2
    if args.live and args.ns:
        print("replay: --live and --ns are exclusive", file=sys.stderr)
        return 2
    try:
        player = Player(args.file, rate=args.rate, keys=args.keys, start_offset_s=args.start_offset,
                        loop=args.loop, ns=args.ns, commands=args.commands)
    except (ValueError, KeyExprError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    if not args.live and not args.ns:
        # its own namespace by default: a live rig (and its recorder) on this router never hears it
        player.target_ns = f"{player.recorded_ns}-replay"
    target_ns = player.target_ns or player.recorded_ns
    topics = player.topics()
    if not topics:
        print("replay: no recorded key matches " + ", ".join(args.keys or ["**"]), file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if zconfig.secured():
        # only the device writes device/**, only the controller goals: a secured rig refuses a replay
        print("replay: a secured router refuses replayed keys; replay into a router of its own: "
              "MICRON_SECURITY=off micron router --listen tcp/127.0.0.1:7450, then "
              "MICRON_SECURITY=off micron replay FILE --endpoint tcp/127.0.0.1:7450", file=sys.stderr)
        return 2
    session = zconfig.open_client(args.endpoint)
    if args.commands:
        live = live_device(session, target_ns)
        if live:
            session.close()
            print(f"replay: a device answers in namespace {target_ns} ({live}): commands are never replayed "
                  "to a live device; replay elsewhere (--ns) or without --commands", file=sys.stderr)
            return 2
    # declared up front: a first put should not pay for a declaration and arrive late
    publishers = {player.key_for(t): session.declare_publisher(player.key_for(t)) for t in topics}

    def publish(key: str, payload: bytes) -> None:
        pub = publishers.get(key)
        if pub is None:
            pub = publishers[key] = session.declare_publisher(key)
        pub.put(payload)

    if not args.quiet:
        print(f"replay: {args.file}: {len(topics)} keys into {target_ns}, {player.info.duration_s:.3f} s recorded, "
              f"rate {args.rate:g}{', looping' if args.loop else ''}", flush=True)
    try:
        stats = player.play(publish, stop=stop)
    finally:
        for pub in publishers.values():
            pub.undeclare()
        session.close()
    if not args.quiet:
        print(f"replay: published {stats.published} messages on {len(stats.by_key)} keys, "
              f"max lateness {stats.max_late_s * 1e3:.1f} ms{' (stopped)' if stop.is_set() else ''}", flush=True)
    return 0


def live_device(session, ns: str, listen_s: float = 1.5) -> str:
    """What shows a device alive in `ns` (its status or the device node's heartbeat), '' if nothing does."""
    import time
    heard: list[str] = []
    subs = [session.declare_subscriber(f"{ns}/{rel}", lambda s, rel=rel: heard.append(rel))
            for rel in ("device/status", "hardware_sim/heartbeat")]
    deadline = time.monotonic() + listen_s
    while not heard and time.monotonic() < deadline:
        time.sleep(0.05)
    for sub in subs:
        sub.undeclare()
    return heard[0] if heard else ""


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("replay", help=cmd_replay.__doc__)
    r.add_argument("file")
    r.add_argument("--rate", type=float, default=1.0, help="playback speed (2: twice as fast)")
    r.add_argument("--loop", action="store_true", help="start over at the end, until stopped")
    r.add_argument("--keys", action="append", default=None, metavar="EXPR",
                   help="only keys matching this Zenoh key expression ('*' one chunk, '**' any); "
                        "absolute or relative to the recorded namespace; repeatable")
    r.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the recording")
    r.add_argument("--commands", action="store_true",
                   help="also replay command keys (**/cmd/**: goals, laser fire, arming, resets); "
                        "left out by default, and refused when a device answers in the target namespace")
    r.add_argument("--ns", default=None, help="publish under this namespace (default: the recorded one + '-replay')")
    r.add_argument("--live", action="store_true", help="publish under the recorded namespace itself (a monitor "
                   "watching it sees the replay); commands stay out while a device is there")
    add_connection_flags(r)
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_replay)
