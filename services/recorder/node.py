"""Recorder node: every key of the namespace but simulator truth (or a chosen set) into MCAP, per
session or into one file.

    micron service recorder                      a file per session: <out_dir>/session.mcap
    micron service recorder --out run.mcap       everything from now until SIGTERM / Ctrl-C

The subscriptions are raw, one per expression the graph lists for the recorder (configs/services.yaml:
every key prefix of the rig but simulator truth, which only scoring reads; a key two of them match is
taken from the first only): samples are not decoded, only queued with their receive time (wall
clock, taken on the zenoh thread) and written as they came. Only `session/state` is decoded, to
open and close session files. Keys the filter refuses are dropped on the zenoh thread, before the
queue. Environment (for `micron up` / compose): MICRON_RECORD_OUT, MICRON_RECORD_KEYS and
MICRON_RECORD_EXCLUDE (comma-separated key expressions), MICRON_RECORD_SKIP_LIVENESS=1,
MICRON_RECORD_COMPRESSION, MICRON_RECORD_FRAMES (webp, png, raw or video: how camera frames are stored).
MICRON_RECORD_COMPRESSION. A failed write (a full disk) is counted and published at once on
`recorder/status` (stats.write_errors, stats.error): the orchestrator aborts the session on it.
MICRON_RECORD_FAIL_WHEN=PATH injects that fault while PATH exists (fault tests).
"""
from __future__ import annotations

import argparse
import logging
import os
import threading
import time

import zenoh

from protocol.graph import includes
from services.node import Node, serve
from services.recorder.frames import DEFAULT_FORMAT, FORMATS
from services.recorder.mcap_writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE
from services.recorder.service import Recorder

log = logging.getLogger("micron.recorder")
STATS_EVERY_S = 0.5


class RawSample:
    """What the zenoh thread queues (not a tuple: Node.dispatch takes tuples for queries)."""
    __slots__ = ("key", "payload", "recv_ns")

    def __init__(self, key: str, payload: bytes, recv_ns: int):
        self.key, self.payload, self.recv_ns = key, payload, recv_ns


def _env_list(name: str) -> list[str]:
    return [e.strip() for e in os.environ.get(name, "").split(",") if e.strip()]


def owned_by(index: int, exprs: tuple[str, ...], ns: str, callback):
    """The callback of subscription `index`, passing on only the keys no earlier expression matches
    (`device/status` meets both `device/**` and `*/status`: one sample, one record)."""
    prefix = f"{ns}/"
    owner: dict[str, int] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        first = owner.get(k)
        if first is None:
            if len(owner) > 4096:   # a flood of made-up keys must not grow it without end
                owner.clear()
            rel = k[len(prefix):] if k.startswith(prefix) else k
            first = owner[k] = next((i for i, e in enumerate(exprs) if includes(e, rel)), index)
        if first == index:
            callback(sample)

    return on_sample


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="micron service recorder", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.environ.get("MICRON_RECORD_OUT") or None,
                   help="record everything into FILE from the start until stopped (no session files)")
    p.add_argument("--keys", action="append", default=None,
                   help="record only keys matching this key expression (repeatable; relative to the "
                        "namespace or absolute; default every key)")
    p.add_argument("--exclude", action="append", default=None, help="never record these (repeatable)")
    p.add_argument("--skip-liveness", action="store_true",
                   default=os.environ.get("MICRON_RECORD_SKIP_LIVENESS", "") not in ("", "0"),
                   help="do not record */heartbeat and */status")
    p.add_argument("--compression", choices=sorted(COMPRESSIONS),
                   default=os.environ.get("MICRON_RECORD_COMPRESSION", "zstd"))
    p.add_argument("--frames", choices=FORMATS, default=os.environ.get("MICRON_RECORD_FRAMES", DEFAULT_FORMAT),
                   help="camera frames stored as lossless WebP (default), PNG, or raw bgr8 as received")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, help="bytes per chunk (uncompressed)")
    p.add_argument("--flush-interval", type=float, default=1.0,
                   help="close a chunk older than this many seconds (bounds what a crash loses)")
    p.add_argument("--default-dir", default="runs", help="where sessions without an out_dir are recorded")
    args = p.parse_args(argv)
    args.keys = args.keys if args.keys is not None else _env_list("MICRON_RECORD_KEYS")
    args.exclude = args.exclude if args.exclude is not None else _env_list("MICRON_RECORD_EXCLUDE")
    return args


def main(argv: list[str]) -> int:
    args = parse(argv)
    node = Node("recorder")
    core = Recorder(node.ns, out=args.out, include=args.keys, exclude=args.exclude,
                    skip_liveness=args.skip_liveness, chunk_size=args.chunk_size, compression=args.compression,
                    flush_interval_s=args.flush_interval, default_dir=args.default_dir, on_reject=node.reject,
                    frames=args.frames, fail_when=os.environ.get("MICRON_RECORD_FAIL_WHEN") or None)
    reported = [0]

    def on_write_error(why: str) -> None:
        node.last_error = why
        if core.write_errors == 1 or time.monotonic() - reported[0] > STATS_EVERY_S:
            reported[0] = time.monotonic()
            publish_stats()
            node.beat()   # now, not at the next heartbeat

    core.on_write_error = on_write_error
    refused = [0]
    lock = threading.Lock()
    last_stats = [0.0]

    def publish_stats() -> None:
        with lock:
            skipped = refused[0]
        st = core.stats()
        st["skipped"] += skipped
        st["queued"] = node.inbox.qsize()
        node.stats.update(st)
        last_stats[0] = time.monotonic()

    def handle(raw: RawSample) -> None:
        core.on_sample(raw.key, raw.payload, raw.recv_ns)
        if time.monotonic() - last_stats[0] > STATS_EVERY_S:
            publish_stats()

    def on_sample(sample: zenoh.Sample) -> None:
        recv_ns = time.time_ns()
        k = str(sample.key_expr)
        if not core.wants(k):
            with lock:
                refused[0] += 1
            return
        node.inbox.put((k, RawSample(k, sample.payload.to_bytes(), recv_ns), handle))

    # every key of the graph but simulator truth (scoring's alone: it keeps truth.mcap itself), each
    # on zenoh's network thread, so that the samples of all of them queue in the order they arrived
    # (a session's first state must open its file before the poses behind it come)
    exprs = node.decl.subscribes
    for i, rel in enumerate(exprs):
        node.subscribe_raw(rel, owned_by(i, exprs, node.ns, on_sample), direct=True)

    def on_idle() -> None:
        core.tick()
        publish_stats()

    def body(n: Node) -> None:
        try:
            n.run(on_idle=on_idle)
            # what was queued before the stop is still recorded (bounded: the flow goes on meanwhile)
            for _ in range(n.inbox.qsize()):
                item = n.next_event(0)  # None for the stop marker: skip it, go on
                if item is not None:
                    n.dispatch(item)
        finally:
            core.close()
            publish_stats()

    return serve(node, body)
