"""Re-run vision (and the tracker) on a recording's frames and compare with what was recorded: the
core of `micron reprocess` (no Zenoh here), a regression check for algorithm changes.

Messages are walked in recorded order and fed the way the live nodes take them:

- vision (services/vision/node.py): left and right frames are paired by seq (a half pair 10 seqs
  old is dropped), each pair goes through one `FramePipeline` as it completes, and a device clock
  going back (`device/asap/pose`) forgets the detectors' hints and the half pairs. The device's
  poses and frames reach vision in the order they reach the recorder (one publisher), so that
  order is vision's. The calibration is not: vision sets it and then publishes it, so a
  `vision/result` recorded after a `vision/calibration` was computed with it, even for frames
  recorded before it (vision ran behind the recorder). Such a pair is triangulated again with that
  calibration (see reprocess_vision._VisionReplay).
- tracker (services/tracker/node.py): every left frame, `vision/calibration`, `vision/surface` and
  `session/plan` go to one `Tracker` in recorded order; a left frame whose stamp goes back resets it.

Calibrations and surfaces are taken as recorded (computing them again would need the orchestrator's
requests). Each new output is matched with the recorded one of the same (stamp_ns, seq), and the
differences are summarised: median, p95, max, mismatch counts, worst frames.
"""
from __future__ import annotations

import time
from pathlib import Path

import protocol
from protocol import messages as m
from orchestrator.bench.reprocess_report import ReprocessReport
from orchestrator.bench.reprocess_tracker import _TrackerReplay
from orchestrator.bench.reprocess_vision import _VisionReplay
from protocol.codec import DecodeError
from services.recorder import reading
from services.recorder.mcap_writer import peek

LIMIT_READ_ON = 2000         # records read past --max-frames for the last pairs' results (~2 s of poses)
DEFAULT_TOLERANCE_PX = 0.05
VIDEO_TOLERANCE_PX = 0.1     # frames recorded as H.264 (lossy): the figure docs/performance.md states
PROGRESS_EVERY = 200         # records between progress callbacks (one per record would cost)


class BadRecording(Exception):
    """The file cannot be reprocessed (missing, not MCAP, or without frame pairs)."""


RELEVANT = ("device/camera/left", "device/camera/right", "device/asap/pose", "vision/result",
            "vision/calibration", "vision/surface", "session/plan", "tracker/pose")


def _pose_stamp(payload: bytes) -> int | None:
    """A pose's stamp without decoding the rest (1 kHz of poses; only the stamp matters to vision)."""
    return peek(payload)[1]


def reprocess(path: str | Path, tracker: bool = True, tolerance_px: float | None = None,
              max_frames: int | None = None, on_progress=None) -> ReprocessReport:
    """Re-run vision (and the tracker) on the recording at `path`; see the module's doc.
    `on_progress(done, total)`: messages read of the file's relevant ones (total 0 when not known).
    `tolerance_px` None: 0.05 px, or 0.1 px for a recording whose frames the recorder stored as video."""
    t0 = time.monotonic()
    path = Path(path)
    if not path.is_file():
        raise BadRecording(f"no such file {path}")
    try:
        info = reading.info(path)
    except reading.NotMcap as exc:
        raise BadRecording(str(exc)) from None
    except Exception as exc:  # a header that does not parse
        raise BadRecording(f"cannot read {path}: {type(exc).__name__}: {exc}") from None
    ns = info.namespace or reading.namespace_of(path)
    if tolerance_px is None:
        frames = info.metadata.get("micron", {}).get("frames") or \
            reading.head_metadata(path).get("micron", {}).get("frames", "")
        tolerance_px = VIDEO_TOLERANCE_PX if frames == "video" else DEFAULT_TOLERANCE_PX
    rel_of = {f"{ns}/{rel}": rel for rel in RELEVANT}
    has = {rel_of[t] for t in info.channels if t in rel_of}
    if not {"device/camera/left", "device/camera/right"} <= has:
        raise BadRecording(f"{path}: no camera frames recorded under {ns}/device/camera/*"
                           + ("" if info.complete else f" (file cut short: {info.stopped_at})"))
    if "vision/result" not in has:
        raise BadRecording(f"{path}: no {ns}/vision/result recorded: nothing to compare with")
    run_tracker = tracker and "tracker/pose" in has
    note = "" if run_tracker else ("not run (--no-tracker)" if not tracker else "no tracker/pose recorded")

    vision = _VisionReplay(tolerance_px)
    trk = _TrackerReplay() if run_tracker else None
    report = ReprocessReport(str(path), info.complete, "" if info.complete else info.stopped_at,
                             info.duration_s, tolerance_px, vision.d, None, note, max_frames=max_frames)
    classes = {"device/camera/left": m.CameraFrame, "device/camera/right": m.CameraFrame,
               "vision/result": m.VisionResult, "vision/calibration": m.Calibration,
               "vision/surface": m.Surface, "session/plan": m.Plan, "tracker/pose": m.TrackerPose}
    limited, after = False, 0      # --max-frames reached; records read since
    total = sum(c.messages for t, c in info.channels.items() if t in rel_of)
    for n_read, rec in enumerate(reading.messages(path, topics=lambda t: t in rel_of), 1):
        if on_progress is not None and n_read % PROGRESS_EVERY == 0:
            on_progress(n_read, total)
        rel = rel_of[rec.topic]
        if rel == "device/asap/pose":
            stamp = _pose_stamp(rec.data)
            if stamp is not None and vision.on_pose_stamp(stamp):
                report.clock_resets += 1
            continue
        try:
            msg = protocol.decode(rec.data, classes[rel], rec.topic)
        except DecodeError:
            report.rejected += 1   # a node drops a malformed sample: so does the replay
            continue
        if rel == "device/camera/left" or rel == "device/camera/right":
            if limited:
                continue
            side = rel.rsplit("/", 1)[1]
            if trk is not None and side == "left" and msg.camera == "left":
                trk.on_frame(msg)
            vision.on_frame(msg, side)
        elif rel == "vision/result":
            vision.on_result(msg)
        elif rel == "vision/calibration":
            report.calibrations += 1
            vision.on_calibration(msg)
            if trk is not None:
                trk.on_calibration(msg)
        elif rel == "vision/surface":
            report.surfaces += 1
            if trk is not None:
                trk.on_surface(msg)
        elif rel == "session/plan":
            report.plans += 1
            if trk is not None:
                trk.on_plan(msg)
        elif rel == "tracker/pose" and trk is not None:
            trk.on_pose(msg)
        if limited:
            after += 1
            # the results of the last pairs come a little later: read on until they have
            if (not vision.awaiting and (trk is None or not trk.awaiting)) or after > LIMIT_READ_ON:
                break
        elif max_frames is not None and vision.d.pairs >= max_frames:
            limited = report.stopped_early = True
    if limited:
        # what was still in flight at the limit is not counted as unmatched
        vision.awaiting.clear()
        vision.orphans.clear()
        if trk is not None:
            trk.awaiting.clear()
            trk.orphans.clear()
    report.vision = vision.finish()
    if trk is not None:
        report.tracker = trk.finish()
    report.wall_s = time.monotonic() - t0
    return report
