"""`micron sim ...`: the simulator's own verbs (snapshot, rates). Glue only; the cores are beside it."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def cmd_snapshot(args: argparse.Namespace) -> int:
    from hardware_sim.snapshot import snapshot
    info = snapshot(args.scenario, args.out, seed=args.seed)
    print(json.dumps(info, indent=2, default=str))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from hardware_sim.bench import main
    main()
    return 0


def cmd_rate(args: argparse.Namespace) -> int:
    """Run the device node (router + hardware_sim only) and measure what a plain subscriber receives."""
    import zenoh

    import protocol
    from orchestrator.cli.launcher import Launcher, free_port
    from protocol import keys as K
    from protocol import messages as m
    from services import zconfig

    ep = f"tcp/127.0.0.1:{free_port()}"
    la = Launcher(endpoint=ep, only=["hardware_sim"], env={"MICRON_CLOCK": args.clock, "MICRON_SCENARIO": args.scenario})
    la.start()
    poses: list[tuple[int, int]] = []
    frames: list[int] = []
    try:
        time.sleep(1.0)
        with zenoh.open(zconfig.client_config(ep)) as s:
            s.declare_subscriber(K.key("device/asap/pose"), lambda x: poses.append(
                (time.monotonic_ns(), protocol.decode(x.payload.to_bytes(), m.AsapPose).stamp_ns)))
            s.declare_subscriber(K.key("device/camera/left"), lambda x: frames.append(time.monotonic_ns()))
            time.sleep(args.seconds)
    finally:
        la.stop()
    if len(poses) < 2:
        print("sim rate: no poses received")
        return 1
    wall_s = (poses[-1][0] - poses[0][0]) / 1e9
    sim_s = (poses[-1][1] - poses[0][1]) / 1e9
    print(f"clock {args.clock}, scenario {args.scenario}, {args.seconds:.0f} s listened")
    print(f"  poses received      {len(poses)}  = {len(poses) / wall_s:.0f} per wall second"
          f" (device stamps advanced {sim_s:.2f} s: {(len(poses) - 1) / sim_s:.0f} Hz of device time)")
    print(f"  left frames         {len(frames)}  = {len(frames) / wall_s:.1f} per wall second")
    print(f"  wall / simulated    {wall_s / sim_s:.3f}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("sim", help="the simulator's verbs: snapshot, bench, rate")
    verbs = p.add_subparsers(dest="sim_verb", required=True)
    s = verbs.add_parser("snapshot", help="write a left/right PNG pair of a scenario")
    s.add_argument("--scenario", default="phantom")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--seed", type=int, default=1)
    s.set_defaults(func=cmd_snapshot)
    b = verbs.add_parser("bench", help="step cost and render rate of each scenario (in process)")
    b.set_defaults(func=cmd_bench)
    r = verbs.add_parser("rate", help="pose and frame rates through the real device node and router")
    r.add_argument("--clock", choices=("realtime", "accelerated"), default="realtime")
    r.add_argument("--scenario", default="clamped")
    r.add_argument("--seconds", type=float, default=5.0)
    r.set_defaults(func=cmd_rate)
