"""`micron inspect`: what a recording holds, in the manner of `ros2 bag info` / `mcap info`.

The rate of a key is its message count over the recording's duration (as `mcap info` computes it),
so a key that spoke only part of the time shows a lower rate than while it spoke.
"""
from __future__ import annotations

import datetime as dt
import json
import os
from typing import Any

from services.recorder import reading


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _when(ns: int | None) -> str:
    if ns is None:
        return "-"
    t = dt.datetime.fromtimestamp(ns // 1_000_000_000, tz=dt.timezone.utc)
    return f"{t:%Y-%m-%d %H:%M:%S}.{ns % 1_000_000_000:09d} UTC ({ns} ns)"


def rate_hz(info: reading.RecordingInfo, ch: reading.ChannelSummary) -> float:
    d = info.duration_s
    return ch.messages / d if d > 0 else 0.0


def inspect_file(path: str | os.PathLike) -> reading.RecordingInfo:
    return reading.info(path)


def format_info(info: reading.RecordingInfo) -> str:
    if info.corrupt_chunks:
        state = f"CORRUPT: {len(info.corrupt_chunks)} of {info.chunks} chunks fail their check"
    elif info.complete:
        state = "complete (footer and summary, every chunk's CRC checks)"
    else:
        state = f"no footer: read up to the last whole chunk (stopped: {info.stopped_at})"
    ns = info.namespace
    lines = [
        f"File:        {info.path}",
        f"Size:        {_size(info.size_bytes)} ({info.size_bytes} bytes)",
        f"State:       {state}",
        f"Duration:    {info.duration_s:.3f} s",
        f"Start:       {_when(info.start_ns)}",
        f"End:         {_when(info.end_ns)}",
        f"Messages:    {info.messages}",
        f"Chunks:      {info.chunks} ({', '.join(info.compression) or '-'})",
    ]
    for bad in info.corrupt_chunks:
        lines.append(f"Corrupt:     chunk {bad}")
    if info.library:
        lines.append(f"Writer:      {info.library}")
    if ns:
        lines.append(f"Namespace:   {ns}")
    lines.append(f"Keys:        {len(info.channels)}")
    rows = [(t, str(c.messages), f"{rate_hz(info, c):.2f}", c.schema or "-")
            for t, c in sorted(info.channels.items())]
    head = ("key", "count", "rate_hz", "schema")
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(4)]
    fmt = "  {:<%d}  {:>%d}  {:>%d}  {:<%d}" % tuple(widths)
    lines.append(fmt.format(*head).rstrip())
    lines += [fmt.format(*r).rstrip() for r in rows]
    return "\n".join(lines)


def as_dict(info: reading.RecordingInfo) -> dict[str, Any]:
    return {
        "path": info.path, "size_bytes": info.size_bytes, "complete": info.complete,
        "stopped_at": info.stopped_at, "corrupt_chunks": info.corrupt_chunks, "duration_s": info.duration_s, "start_ns": info.start_ns,
        "end_ns": info.end_ns, "messages": info.messages, "chunks": info.chunks,
        "compression": info.compression, "library": info.library, "metadata": info.metadata,
        "keys": {t: {"count": c.messages, "rate_hz": rate_hz(info, c), "schema": c.schema,
                     "encoding": c.encoding} for t, c in sorted(info.channels.items())},
    }


def format_json(info: reading.RecordingInfo) -> str:
    return json.dumps(as_dict(info), indent=2)
