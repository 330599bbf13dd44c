"""Read a recording, whole or cut short.

A file with its footer is read through its summary and indexes (`mcap.reader.make_reader`). A file
whose writer died has no footer: it is streamed record by record (`mcap.stream_reader.StreamReader`)
and read up to the last chunk that is whole (its CRC checks), which is what inspect, replay and the
replay driver all see.
"""
from __future__ import annotations

import heapq
import inspect
import io
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from protocol import keys as K

TopicFilter = Callable[[str], bool]
# recent mcap names the inclusive lower bound `starting_at` and deprecates `start_time`; older has only that
_SINCE = "starting_at" if "starting_at" in inspect.signature(SeekingReader.iter_messages).parameters \
    else "start_time"


@dataclass
class Record:
    """One recorded sample."""
    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0


@dataclass
class ChannelSummary:
    topic: str
    schema: str
    encoding: str
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    bytes: int | None = None   # known only when the file was streamed


@dataclass
class RecordingInfo:
    path: str
    size_bytes: int
    complete: bool                  # footer and summary present
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0
    compression: list[str] = field(default_factory=list)
    channels: dict[str, ChannelSummary] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    library: str = ""
    stopped_at: str = ""            # why a streamed read stopped early (a cut-short file)
    corrupt_chunks: list[str] = field(default_factory=list)   # "#i at offset o: why", complete files

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def namespace(self) -> str:
        return self.metadata.get("micron", {}).get("namespace", "")


MAGIC = b"\x89MCAP0\r\n"


class NotMcap(ValueError):
    """The file does not start like an MCAP file: nothing to read, as opposed to a file cut short."""


def _check_magic(path: Path) -> None:
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        raise NotMcap(f"{path} is not an MCAP file (it starts with {head[:8]!r})")


def _has_footer(path: Path) -> bool:
    """MCAP ends with a footer record then the magic; a file cut short does not."""
    size = path.stat().st_size
    if size < 8 + 29 + 8:
        return False
    with open(path, "rb") as f:
        f.seek(-(8 + 29), os.SEEK_END)
        tail = f.read()
    return tail[0] == 0x02 and tail[-8:] == MAGIC


class StreamScan:
    """Records of a file in file order, stopping quietly at the first broken or missing record."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.stopped_at = ""      # '' when the file ended with its footer
        self.chunks = 0
        self.compression: set[str] = set()
        self.library = ""

    def records(self) -> Iterator[Schema | Channel | Message | Metadata]:
        self.stopped_at, self.chunks = "", 0
        with open(self.path, "rb") as f:
            reader = StreamReader(io.BufferedReader(f, 1 << 20), emit_chunks=True)
            it = reader.records
            while True:
                try:
                    rec = next(it)
                    inner = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else None
                except StopIteration:
                    return
                except Exception as exc:  # a cut-short tail fails in many ways (EOF, struct, CRC, zstd, lz4)
                    self.stopped_at = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                    return
                if inner is not None:
                    self.chunks += 1
                    self.compression.add(rec.compression or "none")
                    yield from inner
                elif isinstance(rec, Footer):
                    return
                elif isinstance(rec, Header):
                    self.library = rec.library
                else:
                    yield rec


def messages(path: str | os.PathLike, topics: TopicFilter | None = None, log_time_order: bool = True,
             start_ns: int | None = None, video: str = "decode") -> Iterator[Record]:
    """Every message (of the topics `topics` accepts, logged at or after `start_ns`), in log-time order
    when the file is complete, in file order (which is receive order for this recorder) when it was
    cut short. A complete file skips the chunks before `start_ns` without reading them.
    Frames recorded as H.264 (the recorder's video mode) come back decoded, as bgr8 CameraFrames, so
    callers see pixels whatever the mode; frames before a stream's first keyframe (reading from
    `start_ns` between two) are left out. `video="keep"`: the access units as stored."""
    if video not in ("decode", "keep"):
        raise ValueError(f"video {video!r}: decode or keep")
    records = _messages(path, topics, log_time_order, start_ns)
    if video == "decode":
        from services.recorder.video import decoded
        records = decoded(records)
    yield from records


def _messages(path: str | os.PathLike, topics: TopicFilter | None, log_time_order: bool,
              start_ns: int | None) -> Iterator[Record]:
    path = Path(path)
    _check_magic(path)
    if _has_footer(path):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.chunk_indexes:
                wanted = None if topics is None else \
                    [c.topic for c in summary.channels.values() if topics(c.topic)]
                if wanted == []:
                    return
                since = {_SINCE: start_ns} if start_ns is not None else {}
                for schema, channel, msg in reader.iter_messages(topics=wanted, log_time_order=log_time_order,
                                                                 **since):
                    yield Record(channel.topic, schema.name if schema else "", msg.log_time, msg.publish_time,
                                 msg.data, msg.sequence)
                return
    yield from _stream_messages(StreamScan(path), topics, start_ns)


TRUTH_FILE = "truth.mcap"


def truth_file(session_file: str | os.PathLike) -> Path:
    """Where scoring kept the truth of the session recorded in `session_file`: `truth.mcap` beside
    `session.mcap` (`truth-N.mcap` beside `session-N.mcap`)."""
    p = Path(session_file)
    stem = p.stem
    suffix = stem[len("session"):] if stem.startswith("session") else ""
    return p.with_name(f"truth{suffix}.mcap")


def run_messages(path: str | os.PathLike, topics: TopicFilter | None = None) -> Iterator[Record]:
    """A run's messages with the simulator truth scoring kept, merged in log-time order: `path` is a
    run folder (its session.mcap) or a recording; its truth file is read when there is one (the
    recorder never hears truth: only scoring does)."""
    path = Path(path)
    session = path / "session.mcap" if path.is_dir() else path
    truth = truth_file(session)
    streams = [messages(session, topics)]
    if truth.exists() and truth != session:
        streams.append(messages(truth, topics))
    yield from heapq.merge(*streams, key=lambda r: r.log_time_ns)


def _stream_messages(scan: StreamScan, topics: TopicFilter | None, start_ns: int | None) -> Iterator[Record]:
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, bool]] = {}
    for rec in scan.records():
        if isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is not None and ch[2] and (start_ns is None or rec.log_time >= start_ns):
                yield Record(ch[0], ch[1], rec.log_time, rec.publish_time, rec.data, rec.sequence)
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel) and rec.id not in channels:
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""), topics is None or topics(rec.topic))


def info(path: str | os.PathLike) -> RecordingInfo:
    """What is in a recording: from its summary when complete, else by streaming it."""
    path = Path(path)
    _check_magic(path)
    out = RecordingInfo(str(path), path.stat().st_size, complete=False)
    if _has_footer(path):
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                st = summary.statistics
                out.complete = True
                out.messages = st.message_count
                out.start_ns, out.end_ns = (st.message_start_time, st.message_end_time) if st.message_count \
                    else (None, None)
                out.chunks = st.chunk_count
                out.compression = sorted({ci.compression or "none" for ci in summary.chunk_indexes})
                for cid, ch in summary.channels.items():
                    sc = summary.schemas.get(ch.schema_id)
                    out.channels[ch.topic] = ChannelSummary(ch.topic, sc.name if sc else "", ch.message_encoding,
                                                            st.channel_message_counts.get(cid, 0))
                out.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                out.library = reader.get_header().library
                out.corrupt_chunks = corrupt_chunks(f, summary.chunk_indexes)
                return out
    scan = StreamScan(path)
    schemas: dict[int, str] = {}
    by_id: dict[int, ChannelSummary] = {}
    for rec in scan.records():
        if isinstance(rec, Message):
            cs = by_id.get(rec.channel_id)
            if cs is None:
                continue
            t = rec.log_time
            cs.messages += 1
            cs.bytes = (cs.bytes or 0) + len(rec.data)
            cs.first_ns = t if cs.first_ns is None else min(cs.first_ns, t)
            cs.last_ns = t if cs.last_ns is None else max(cs.last_ns, t)
            out.messages += 1
            out.start_ns = t if out.start_ns is None else min(out.start_ns, t)
            out.end_ns = t if out.end_ns is None else max(out.end_ns, t)
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel) and rec.id not in by_id:  # the summary repeats channels: keep the first
            cs = ChannelSummary(rec.topic, schemas.get(rec.schema_id, ""), rec.message_encoding)
            by_id[rec.id] = out.channels[rec.topic] = cs
        elif isinstance(rec, Metadata):
            out.metadata[rec.name] = dict(rec.metadata)
    out.chunks = scan.chunks
    out.compression = sorted(scan.compression)
    out.library = scan.library
    out.stopped_at = scan.stopped_at or "no footer"
    return out


def corrupt_chunks(f, chunk_indexes) -> list[str]:
    """Each chunk the summary lists, read at its offset and checked against its CRC (an intact footer
    says nothing about the bytes in between)."""
    bad = []
    for i, ci in enumerate(sorted(chunk_indexes, key=lambda c: c.chunk_start_offset)):
        try:
            f.seek(ci.chunk_start_offset)
            rec = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            if not isinstance(rec, Chunk):
                raise ValueError(f"a {type(rec).__name__} record where the index puts a chunk")
            breakup_chunk(rec, validate_crc=True)
        except Exception as exc:   # CRC, decompression, framing: each says the chunk is unusable
            bad.append(f"#{i} at offset {ci.chunk_start_offset}: {type(exc).__name__}: {exc}"[:300])
    return bad


def head_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Metadata records written before the first chunk (the recorder writes its own there): cheap on
    any file, complete or not."""
    out: dict[str, dict[str, str]] = {}
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f, emit_chunks=True).records:
                if isinstance(rec, Metadata):
                    out[rec.name] = dict(rec.metadata)
                elif isinstance(rec, (Chunk, Message, Footer)):
                    break
    except Exception:  # a file cut short before its first chunk: no metadata, not an error here
        pass
    return out


def namespace_of(path: str | os.PathLike) -> str:
    """The namespace the recorder wrote in the file's metadata, else this process's."""
    return head_metadata(path).get("micron", {}).get("namespace", "") or K.namespace()


def counts(path: str | os.PathLike) -> Counter:
    """Messages per topic (a test and tooling helper)."""
    return Counter({t: c.messages for t, c in info(path).channels.items()})
