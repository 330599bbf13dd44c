"""The recorder's video settings measured on rendered frames: size, encode CPU, and what the loss does
to the beam and tip detections against the raw frames.

    python -m orchestrator.bench.video_bench [--frames 90] [--scenario handheld] [--seed 1]
        [--settings "crf=12; luma_sigma_px=0; preset=superfast"] [--recording RUN/session.mcap --from-seq 300]

Renders `--frames` stereo pairs along a smooth sweep at the camera's pace (33 ticks a frame), or takes
them from a session's raw recording (`--recording`: tremor, burns, the live beam), encodes
each camera's stream with each setting (services/recorder/video.py's VideoSettings), decodes it, and runs vision's
FramePipeline (uncalibrated, hints carried frame to frame as the live node does) on the raw and on the
decoded pairs. Prints per setting: bytes per frame, MiB per simulated second (2 cameras x 30 Hz),
encode and decode CPU ms per frame (one thread), and the beam and tip differences in px (p95, max).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from services.recorder import video as vid

RATE_HZ = 30
CAMERAS = 2


def render(n: int, scenario: str, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    from orchestrator.bench.simdata import scan
    return [(s.left, s.right) for s in scan(n, seed=seed, scenario=scenario, path="sweep", sweep_period=300,
                                            settle_ticks=1000 // RATE_HZ)]


def from_recording(path: str, first_seq: int, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` stereo pairs of a recording (raw or lossless frames: a session's own), from seq `first_seq`."""
    import protocol
    from protocol import messages as m
    from services.recorder import reading
    got: dict[int, dict[str, np.ndarray]] = {}
    for rec in reading.messages(path, topics=lambda t: t.endswith(("device/camera/left", "device/camera/right"))):
        f = protocol.decode(rec.data, m.CameraFrame, rec.topic)
        if first_seq <= f.seq < first_seq + n:
            got.setdefault(f.seq, {})[f.camera] = f.image().copy()
        elif f.seq >= first_seq + n:
            break
    return [(d["left"], d["right"]) for _, d in sorted(got.items()) if len(d) == 2]


def detections(pairs) -> list[dict[str, np.ndarray | None]]:
    from services.vision.pipeline import FramePipeline, _px
    fp = FramePipeline()
    out = []
    for left, right in pairs:
        got = {}
        for side, img in (("left", left), ("right", right)):
            beam, tip = fp._detect(img, side)
            got[f"beam_{side}"], got[f"tip_{side}"] = _px(beam), _px(tip)
        out.append(got)
    return out


def compare(want, have) -> dict[str, object]:
    diffs: dict[str, list[float]] = {"beam": [], "tip": []}
    valid_mismatch = 0
    for a, b in zip(want, have):
        for k, va in a.items():
            vb = b[k]
            if (va is None) != (vb is None):
                valid_mismatch += 1
            elif va is not None:
                diffs[k.split("_")[0]].append(float(np.linalg.norm(va - vb)))
    out: dict[str, object] = {"valid_mismatch": valid_mismatch}
    for k, d in diffs.items():
        a = np.array(d) if d else np.zeros(1)
        out[f"{k}_n"], out[f"{k}_p95"], out[f"{k}_max"] = len(d), float(np.percentile(a, 95)), float(a.max())
    return out


def measure(pairs, settings: vid.VideoSettings) -> tuple[dict[str, float], list]:
    h, w = pairs[0][0].shape[:2]
    encs = [vid.StreamEncoder(w, h, settings) for _ in range(CAMERAS)]
    decs = [vid.StreamDecoder() for _ in range(CAMERAS)]
    nbytes, enc_s, dec_s, key_bytes = 0, 0.0, 0.0, 0
    decoded = []
    for pair in pairs:
        out = []
        for cam, img in enumerate(pair):
            t = time.thread_time()
            data = encs[cam].encode(img)
            enc_s += time.thread_time() - t
            nbytes += len(data)
            key_bytes += len(data) if vid.is_keyframe(data) else 0
            t = time.thread_time()
            back = decs[cam].decode(data)
            dec_s += time.thread_time() - t
            out.append(back)
        decoded.append(tuple(out))
    n = len(pairs) * CAMERAS
    return {"bytes_per_frame": nbytes / n, "key_share": key_bytes / nbytes,
            "mib_per_sim_s": nbytes / n * CAMERAS * RATE_HZ / 2**20,
            "encode_ms": 1e3 * enc_s / n, "decode_ms": 1e3 * dec_s / n}, decoded


FIELDS = {f.name: f.type for f in dataclasses.fields(vid.VideoSettings)}


def parse_settings(text: str) -> list[vid.VideoSettings]:
    """'crf=12 luma_sigma_px=0; preset=superfast' -> settings that differ from the recorder's so."""
    out = []
    for item in text.split(";"):
        kw = {}
        for pair in item.split():
            k, v = pair.split("=", 1)
            if k not in FIELDS:
                raise SystemExit(f"--settings: no field {k!r} (one of {', '.join(FIELDS)})")
            kw[k] = type(getattr(vid.DEFAULT, k))(v)
        out.append(dataclasses.replace(vid.DEFAULT, **kw))
    return out


def describe(s: vid.VideoSettings) -> str:
    diff = [f"{f}={getattr(s, f)}" for f in FIELDS if getattr(s, f) != getattr(vid.DEFAULT, f)]
    return " ".join(diff) or "the recorder's"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--scenario", default="handheld")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--recording", default=None,
                    help="take the frames from this recording (a raw or webp session.mcap) instead of rendering")
    ap.add_argument("--from-seq", type=int, default=0, help="with --recording: the first frame pair's seq")
    ap.add_argument("--settings", default="",
                    help="settings to measure, ';' between them, each as changes to the recorder's: "
                         "'crf=12 gop=60; preset=superfast' ('' : the recorder's own)")
    a = ap.parse_args(argv)
    if a.recording:
        pairs = from_recording(a.recording, a.from_seq, a.frames)
        what = f"recorded pairs ({a.recording}, seq {a.from_seq}-{a.from_seq + len(pairs) - 1})"
    else:
        pairs = render(a.frames, a.scenario, a.seed)
        what = f"rendered pairs ({a.scenario}, seed {a.seed})"
    want = detections(pairs)
    raw = pairs[0][0].nbytes
    print(f"{len(pairs)} {what}, raw {raw} bytes a frame")
    print("| settings | bytes / raw | IDR share | MiB per simulated s | encode ms | "
          "decode ms | beam px p95 / max (n) | tip px p95 / max (n) | valid mismatches |")
    print("|---|---:|---:|---:|---:|---:|---|---|---:|")
    for s in parse_settings(a.settings):
        fig, decoded = measure(pairs, s)
        c = compare(want, detections(decoded))
        print(f"| {describe(s)} | {fig['bytes_per_frame'] / raw:.4f} | "
              f"{fig['key_share']:.2f} | {fig['mib_per_sim_s']:.2f} | {fig['encode_ms']:.1f} | "
              f"{fig['decode_ms']:.1f} | {c['beam_p95']:.3f} / {c['beam_max']:.3f} ({c['beam_n']}) | "
              f"{c['tip_p95']:.3f} / {c['tip_max']:.3f} ({c['tip_n']}) | {c['valid_mismatch']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
