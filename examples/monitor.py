#!/usr/bin/env python3
"""A stand-alone monitor of a micron rig: zenoh-python and msgpack only, nothing from this project.

It prints the session's phase as it changes, each burn with its aim error as the controller
estimated it when it asked to fire, and the scoring service's errors (from the simulator's truth)
when they come. Everything it reads is described in docs/protocol.md.

    pip install eclipse-zenoh msgpack
    python examples/monitor.py                        # until Ctrl-C
    python examples/monitor.py --until-done           # until the next session has ended
    python examples/monitor.py --connect tcp/10.0.0.5:7447 --namespace micron/rig1
"""
import argparse
import json
import os
import queue
import struct
import sys
import time

import msgpack
import zenoh


def array(a):
    """A wire array {dtype, shape, data} as nested lists (float64 and int64 are all this needs)."""
    fmt = {"float64": "d", "int64": "q"}[a["dtype"]]
    flat = list(struct.unpack("<%d%s" % (len(a["data"]) // 8, fmt), a["data"]))
    for n in reversed(a["shape"][1:]):
        flat = [flat[i:i + n] for i in range(0, len(flat), n)]
    return flat


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    p.add_argument("--namespace", default="micron/rig0")
    # a secured router (the default) wants an identity: the read-only `monitor` one fits a viewer
    p.add_argument("--user", default="monitor", help="username (an identity); '' for an unsecured router")
    state = os.environ.get("MICRON_STATE_DIR") or os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".micron")
    p.add_argument("--password-file", default=os.path.join(state, "identities", "monitor", "password"),
                   help="that identity's password (made by `micron up` in its state folder)")
    p.add_argument("--until-done", action="store_true", help="exit once a session has run and ended")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds (0: never)")
    args = p.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", '["%s"]' % args.connect)
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.user:
        with open(args.password_file) as f:
            password = f.read().strip()
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": args.user, "password": password}))

    # zenoh calls back on its own threads: hand every sample to the main thread, in order
    inbox = queue.Queue()
    ns = args.namespace.strip("/")
    keys = ["session/state", "session/plan", "device/cmd/laser", "device/laser/event", "scoring/result"]
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(
            "%s/%s" % (ns, rel), lambda s, rel=rel: inbox.put((rel, s.payload.to_bytes()))) for rel in keys]
        print("listening on %s under %s/ (Ctrl-C stops)" % (args.connect, ns), flush=True)
        phase, ran, estimate, targets, scored, verdict = None, False, {}, {}, {}, None
        deadline = time.monotonic() + args.timeout if args.timeout else None
        try:
            while deadline is None or time.monotonic() < deadline:
                try:
                    rel, payload = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                msg = msgpack.unpackb(payload, raw=False)
                if rel == "session/state":
                    if msg["phase"] != phase:
                        phase = msg["phase"]
                        print("phase %-11s burns %d/%d  %s" % (phase, msg["burnt"], msg["planned"], msg["detail"]),
                              flush=True)
                        if phase not in ("idle", "done", "aborted"):
                            ran = True
                        elif ran and args.until_done:
                            # the scoring service speaks during the report phase: a moment for a late verdict
                            deadline = time.monotonic() + (2.0 if phase == "done" and not scored else 0.0)
                elif rel == "session/plan":
                    targets = {t["target_id"]: array(t["uv_mm"]) for t in msg["targets"]}
                    estimate.clear()
                    scored.clear()
                    print("plan %d: %d targets, threshold %g um" % (msg["plan_id"], len(targets), msg["threshold_um"]),
                          flush=True)
                elif rel == "device/cmd/laser":
                    estimate[msg["target_id"]] = msg["beam_error_um"]   # the controller's, as it asked to fire
                elif rel == "device/laser/event":
                    tid = msg["target_id"]
                    if msg["fired"]:
                        uv = targets.get(tid)
                        where = " at (%.2f, %.2f) mm" % tuple(uv) if uv else ""
                        print("burn %d on target %d%s: aim error %.1f um (controller estimate)"
                              % (msg["burn_id"], tid, where, estimate.get(tid, float("nan"))), flush=True)
                    else:
                        print("fire on target %d refused: %s" % (tid, ", ".join(msg["refusals"])), flush=True)
                elif rel == "scoring/result":
                    # published as the scores come in: print each target's error once
                    for t in msg["targets"]:
                        if t["burnt"] and scored.get(t["target_id"]) != t["error_um"]:
                            scored[t["target_id"]] = t["error_um"]
                            print("scored target %d: error %.1f um (from truth)" % (t["target_id"], t["error_um"]),
                                  flush=True)
                    s = msg["summary"]
                    if msg["image_summary"] and s.get("mean_um") is not None and s != verdict:
                        verdict = s
                        print("scored: %s/%s burnt, mean %.1f um, max %.1f um"
                              % (s.get("burnt"), s.get("planned"), s["mean_um"], s.get("max_um") or 0.0), flush=True)
        except KeyboardInterrupt:
            pass
        for sub in subs:
            sub.undeclare()
    return 0 if (ran or not args.until_done) else 1


if __name__ == "__main__":
    sys.exit(main())
