"""The recorder service's core: which file is open and what goes into it (no zenoh here).

Two modes:
- fixed file (`out`): everything the filter lets through, from the start until closed;
- sessions (default): a file opens when `session/state` shows a session running (the phase leaves
  `idle`, normally for `calibrate`) and closes when the phase becomes `done` or `aborted` (or `idle`
  again). The file is `<out_dir>/session.mcap` (or `file_name`); a file already there is never
  overwritten (the next free `session-N.mcap` is used, e.g. after a recorder restart mid-session).
  The state message that opens a file is its first message, the one that closes it its last.
  With `default_dir=None` a session without an `out_dir` is not recorded.
"""
from __future__ import annotations

import datetime as dt
import errno
import logging
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import protocol
from protocol import messages as m
from services.recorder import frames as fr
from services.recorder.keyexpr import KeyFilter
from services.recorder.mcap_writer import DEFAULT_CHUNK_SIZE, SessionRecorder

log = logging.getLogger("micron.recorder")

STATE_KEY = "session/state"
SESSION_FILE = "session.mcap"
ENDED = ("done", "aborted")
LIVENESS_KEYS = ("*/heartbeat", "*/status")


def free_path(directory: Path, name: str = SESSION_FILE) -> Path:
    """`directory/name`, or `stem-N.suffix` with the first N that does not exist."""
    p = directory / name
    n = 1
    stem, suffix = Path(name).stem, Path(name).suffix
    while p.exists():
        p = directory / f"{stem}-{n}{suffix}"
        n += 1
    return p


class Recorder:
    def __init__(self, ns: str, out: str | Path | None = None, include: Iterable[str] | None = None,
                 exclude: Iterable[str] | None = None, skip_liveness: bool = False,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = "zstd",
                 flush_interval_s: float | None = 1.0, default_dir: str | Path | None = "runs",
                 on_reject: Callable[[str, Exception], None] | None = None, frames: str = fr.DEFAULT_FORMAT,
                 encoder_workers: int = 2, on_write_error: Callable[[str], None] | None = None,
                 fail_when: str | Path | None = None, file_name: str = SESSION_FILE):
        self.ns = ns.strip("/")
        self.file_name = file_name
        self.state_key = f"{self.ns}/{STATE_KEY}"
        self.out = Path(out) if out else None
        excluded = list(exclude or []) + (list(LIVENESS_KEYS) if skip_liveness else [])
        self.filter = KeyFilter(include=include, exclude=excluded, ns=self.ns)
        self.chunk_size, self.compression, self.flush_interval_s = chunk_size, compression, flush_interval_s
        self.default_dir = Path(default_dir) if default_dir is not None else None
        self.on_reject = on_reject or (lambda key, exc: log.warning("%s", exc))
        self.rec: SessionRecorder | None = None
        if frames not in fr.FORMATS:
            raise ValueError(f"frames {frames!r}: one of {', '.join(fr.FORMATS)}")
        self.frame_keys = {f"{self.ns}/{k}" for k in fr.CAMERA_KEYS}
        self.frames_format = frames     # in each file's metadata: readers know a lossy (video) recording
        # frames (and whatever arrives behind them) reach the file through the encoder, in order
        self.encoder = None if frames == "raw" else fr.OrderedEncoder(frames, self._write, workers=encoder_workers)
        self.session_dir: Path | None = None
        self.phase = ""
        self._open_session: tuple[str, int] = ("", 0)   # scenario and seed of the session being opened
        self.failed_dir: Path | None = None
        self.error = ""
        self.files: list[str] = []
        self.messages = 0          # recorded, every file
        self.bytes = 0
        self.idle = 0              # arrived while no file was open
        self.skipped = 0           # refused by the key filter
        self.write_errors = 0      # writes that failed (a full disk): the orchestrator aborts on them
        self.on_write_error = on_write_error or (lambda why: None)
        # fault injection: while this file exists every write fails as on a full disk
        self.fail_when = Path(fail_when) if fail_when else None
        if self.out is not None:
            self._open(self.out)

    # ------------------------------------------------------------ files
    def _open(self, path: Path, extra: dict[str, str] | None = None) -> None:
        meta = {"namespace": self.ns, "mode": "file" if self.out else "session", "frames": self.frames_format,
                **(extra or {})}
        self.rec = SessionRecorder(path, chunk_size=self.chunk_size, compression=self.compression,
                                   flush_interval_s=self.flush_interval_s, metadata=meta)
        self.files.append(str(path))
        log.info("recorder: recording into %s", path)

    def _write(self, key: str, payload: bytes, recv_ns: int) -> None:
        """Into the open file (the frame encoder's sink too); a failure (a full disk) is counted and told."""
        if self.rec is None:
            return
        try:
            if self.fail_when is not None and self.fail_when.exists():
                raise OSError(errno.ENOSPC, "No space left on device (injected)")
            self.rec.write(key, payload, recv_ns)
        except OSError as exc:
            self._write_failed(exc)

    def _close(self) -> None:
        if self.rec is None:
            return
        if self.encoder is not None:
            self.encoder.drain()
            self.encoder.new_streams()
        rec, self.rec, self.session_dir = self.rec, None, None
        try:
            rec.close()
        except OSError as exc:
            self.write_errors += 1
            self.error = f"closing {rec.path} failed: {exc}"
            log.error("recorder: %s", self.error)
            return
        log.info("recorder: closed %s (%d messages, %.1f MB of payload, %.1f MB on disk)", rec.path,
                 rec.stats.messages, rec.stats.bytes / 1e6, rec.size_bytes / 1e6)

    def _session_dir(self, out_dir: str) -> Path | None:
        if out_dir:
            return Path(out_dir)
        if self.default_dir is None:   # only into the orchestrator's folders (scoring's truth file)
            return None
        # no directory from the orchestrator: still record, somewhere predictable
        return self.default_dir / f"session-{dt.datetime.now(dt.timezone.utc):%Y%m%dT%H%M%SZ}"

    def _on_state(self, payload: bytes, key: str) -> tuple[bool, bool]:
        """(open before writing, close after writing) for one session/state sample."""
        try:
            st = protocol.decode(payload, m.SessionState, key)
        except protocol.DecodeError as exc:
            self.on_reject(key, exc)
            return False, False
        self.phase = st.phase
        if self.out is not None:
            return False, False
        if st.phase in ENDED or st.phase == "idle":
            return False, self.rec is not None
        wanted = Path(st.out_dir) if st.out_dir else self.session_dir
        if self.rec is not None and wanted == self.session_dir:
            return False, False
        if self.rec is None and wanted is not None and wanted == self.failed_dir:
            return False, False  # already failed to open there: not again at every state message
        self._close()  # a new session while one was open: the old one ends here
        self.session_dir = self._session_dir(st.out_dir)
        self._open_session = (st.scenario, st.seed)
        return self.session_dir is not None, False

    # ------------------------------------------------------------ samples
    def wants(self, key: str) -> bool:
        """Worth queueing: recorded keys, and the session state that opens and closes files."""
        return key == self.state_key or self.filter(key)

    def on_sample(self, key: str, payload: bytes, recv_ns: int) -> None:
        """One sample as received (key, raw payload, wall-clock receive time)."""
        open_first = close_after = False
        if key == self.state_key:
            open_first, close_after = self._on_state(payload, key)
        if open_first:
            scenario, seed = self._open_session
            try:
                self._open(free_path(self.session_dir, self.file_name), {"scenario": scenario, "seed": str(seed),
                                                         "out_dir": str(self.session_dir)})
                self.failed_dir = None
            except OSError as exc:
                self.failed_dir, self.error = self.session_dir, f"cannot record into {self.session_dir}: {exc}"
                log.error("recorder: %s", self.error)
        if not self.filter(key):
            self.skipped += 1
        elif self.rec is None:
            self.idle += 1
        elif self.encoder is not None:
            self.encoder.submit(key, payload, recv_ns, key in self.frame_keys)
            self.messages += 1
            self.bytes += len(payload)
        else:
            self._write(key, payload, recv_ns)
            self.messages += 1
            self.bytes += len(payload)
        if close_after:
            self._close()

    def _write_failed(self, exc: OSError) -> None:
        self.write_errors += 1
        self.error = f"write into {self.rec.path if self.rec else '?'} failed: {exc}"
        if self.write_errors <= 3 or self.write_errors % 1000 == 0:
            log.error("recorder: %s (%d write errors)", self.error, self.write_errors)
        self.on_write_error(self.error)

    def tick(self) -> None:
        """Close a chunk left open too long by a quiet stream (call when idle)."""
        if self.encoder is not None:
            self.encoder.flush_ready()
        if self.rec is not None:
            try:
                self.rec.tick(time.time_ns())
            except OSError as exc:
                self._write_failed(exc)

    def close(self) -> None:
        self._close()
        if self.encoder is not None:
            self.encoder.close()

    def stats(self) -> dict[str, Any]:
        rec = self.rec
        return {"messages": self.messages, "bytes": self.bytes, "file": str(rec.path) if rec else "",
                "file_messages": rec.stats.messages if rec else 0, "file_bytes": rec.size_bytes if rec else 0,
                "files": len(self.files), "idle": self.idle, "skipped": self.skipped, "phase": self.phase,
                "error": self.error, "write_errors": self.write_errors, **({} if self.encoder is None else {
                    "frames_encoded": self.encoder.stats.encoded, "frames_stored_raw": self.encoder.stats.stored_raw,
                    "frame_bytes_in": self.encoder.stats.bytes_in, "frame_bytes_out": self.encoder.stats.bytes_out,
                    "frame_encode_cpu_s": round(self.encoder.stats.cpu_s, 3)})}
