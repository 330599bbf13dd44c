"""`micron reprocess`: re-running vision and the tracker on a recording gives its outputs back, and a
changed detector is reported as different.

The recording is made by the real VisionNode and TrackerNode (services/*/node.py) on frames the
simulator renders (clamped slide), through a stand-in for the node's transport that records every
put with the real SessionRecorder in the order it happens, as the recorder would receive it. The
calibration in it is vision's own, computed from those frames on a `calibrate` request.
"""
from __future__ import annotations

import dataclasses
from collections import defaultdict

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("hardware_sim.world")

import protocol  # noqa: E402
import orchestrator.cli.app as cli  # noqa: E402
from protocol import messages as m  # noqa: E402
from services.recorder import reading  # noqa: E402
from services.recorder.mcap_writer import SessionRecorder  # noqa: E402
from services.vision import beam as beam_finder  # noqa: E402
from orchestrator.bench import reprocess as rp  # noqa: E402

NS = "micron/rig0"
T0_NS = 1_700_000_000_000_000_000     # wall-clock origin of the log times
FRAME_NS = 33_333_333
CAL_FRAMES = 16                       # random poses for the calibration (12 needed with the tip found)
TREAT_FRAMES = 10                     # then a smooth sweep, calibrated, the beam hints carried on


@pytest.fixture(scope="module")
def samples():
    from hardware_sim.world import World
    from orchestrator.bench.simdata import scan
    w = World.from_scenario("clamped", seed=1)
    out = list(scan(CAL_FRAMES, seed=1, world=w))
    out += list(scan(TREAT_FRAMES, seed=2, world=w, path="sweep", sweep_period=60, settle_ticks=20))
    return out


class _Bus:
    """The router and the recorder: a put is recorded and handed to the subscribed nodes, decoded as
    theirs would be. A node with a `lag` gets everything (requests too) in order but that many
    triggers after the recorder, as a node running behind in real time."""

    def __init__(self, rec: SessionRecorder):
        self.rec, self.t_ns, self.trigger = rec, T0_NS, 0
        self.subs: dict[str, list] = defaultdict(list)
        self.inbox: list = []           # (trigger, callable) for the lagging nodes

    def put(self, rel: str, msg) -> None:
        payload = msg.encode()
        self.t_ns += 1_000
        self.rec.write(f"{NS}/{rel}", payload, self.t_ns)
        for view, cb in self.subs[rel]:
            self.call(view, cb, protocol.decode(payload, type(msg), rel))

    def call(self, view, fn, *args) -> None:
        if view.lag:
            self.inbox.append((self.trigger, lambda: fn(*args)))
        else:
            fn(*args)

    def next_trigger(self, lag: int) -> None:
        """Deliver what the lagging nodes are due (everything when lag is 0), then count a trigger."""
        while self.inbox and self.inbox[0][0] <= self.trigger - lag:
            self.inbox.pop(0)[1]()
        self.trigger += 1


class _NodeView:
    """What VisionNode and TrackerNode use of services.node.Node."""

    def __init__(self, bus: _Bus, lag: int = 0):
        self.bus, self.lag, self.stats, self.last_error = bus, lag, {}, ""

    def subscribe(self, rel, cb, **kw):
        self.bus.subs[rel].append((self, cb))

    def queryable(self, *_):
        pass

    def liveliness_token(self, *_):
        pass

    def publish(self, rel, msg):
        self.bus.put(rel, msg)


def _record(path, samples, lag: int = 0, second_run: int = 0):
    from services.tracker.node import TrackerNode
    from services.vision.node import VisionNode
    from services.geometry.plane import fit_plane, plane_homography

    with SessionRecorder(path, metadata={"namespace": NS}) as rec:
        bus = _Bus(rec)
        view = _NodeView(bus, lag)
        vision = VisionNode(view, None)
        vision.drain_timeout_s = 0.0      # the bus delivers nothing while a request is answered
        TrackerNode(_NodeView(bus))
        q0 = np.array([0.0, 0.0, 0.0, 1.0])
        replies = []

        def calibrate(end_ns):
            replies.append(vision.on_request(m.VisionRequest(action="calibrate", start_ns=0, end_ns=end_ns, path="")))
            cal = replies[-1].calibration
            assert replies[-1].ok, replies[-1].error
            # the orchestrator's part: a surface (from the slide's true beam hits) and a plan on it
            hits = np.array([x.truth.beam_hit_mm for x in samples])
            plane = fit_plane(hits, threshold_mm=0.05)
            bus.put("vision/surface", m.Surface(
                surface_id=7, normal=plane.normal, point_mm=plane.point_mm, axis_u=plane.axis_u,
                axis_v=plane.axis_v, inliers=len(hits), samples=len(hits), rms_mm=float(plane.rms_mm),
                H=plane_homography(cal.M_left, cal.M_right, plane)))
            bus.put("session/plan", m.Plan(plan_id=1, stamp_ns=end_ns, targets=[m.Target(
                target_id=0, uv_mm=np.zeros(2), p_mm=plane.point_mm)], zones=[], threshold_um=100.0,
                surface_id=7))

        # a second run (its first `second_run` frames) after a simulator reset: the clock and seqs start over
        runs = [samples, samples[:second_run]] if second_run else [samples]
        for run, i, s in ((run, i, s) for run, these in enumerate(runs) for i, s in enumerate(these)):
            stamp, seq = (i + 1) * FRAME_NS, i + 1
            bus.put("device/asap/pose", m.AsapPose(
                stamp_ns=stamp, seq=i, platform_p_mm=s.p_mm, platform_q_xyzw=Rotation.from_matrix(s.R).as_quat(),
                handle_p_mm=np.zeros(3), handle_q_xyzw=q0, frame_seq=seq, frame_stamp_ns=stamp, lockstep=False,
                run_id=run, answer=True))
            # the right image first now and then: the node pairs them whatever their order
            for cam, img in ((("right", s.right), ("left", s.left)) if i % 3 == 1 else
                             (("left", s.left), ("right", s.right))):
                bus.put(f"device/camera/{cam}", m.CameraFrame(stamp_ns=stamp, seq=seq, camera=cam, width_px=800,
                                                              height_px=600, encoding="bgr8", data=img.tobytes()))
            if i == CAL_FRAMES - 1 and run == 0:
                # the request queues behind the frames vision has not reached yet; frames that come
                # meanwhile are recorded before the calibration and processed after it
                bus.call(view, calibrate, stamp)
            bus.next_trigger(lag)
        for _ in range(lag + 1):
            bus.next_trigger(lag)
        assert len(replies) == 1
    return path


@pytest.fixture(scope="module")
def recording(samples, tmp_path_factory):
    return _record(tmp_path_factory.mktemp("rep") / "session.mcap", samples)


def _order(path):
    """(kind, stamp_ns, calibrated) in recorded order: frames, results and calibrations."""
    out = []
    for r in reading.messages(path):
        rel = r.topic[len(NS) + 1:]
        if rel == "device/camera/left":
            out.append(("frame", r.publish_time_ns, None))
        elif rel == "vision/result":
            v = protocol.decode(r.data, m.VisionResult)
            out.append(("result", v.stamp_ns, v.calibrated))
        elif rel == "vision/calibration":
            out.append(("calibration", None, None))
    return out


def test_reprocess_gives_the_recorded_beams_back(recording, capsys, tmp_path):
    n = CAL_FRAMES + TREAT_FRAMES
    r = rp.reprocess(recording)
    v = r.vision
    assert (v.pairs, v.compared, v.without_recorded, v.recorded_without_frames) == (n, n, 0, 0)
    assert r.calibrations == 1 and r.surfaces == 1 and r.plans == 1
    assert v.beam_valid_mismatch == v.tip_valid_mismatch == v.calibrated_mismatch == 0
    assert v.beam_left_px.n >= 8 and v.beam_left_px.max <= 0.05 and v.beam_right_px.max <= 0.05
    assert v.beam_mm_um.n >= 4 and v.beam_mm_um.max <= 1.0      # calibrated frames triangulated alike
    assert v.tip_left_px.n >= n - 2 and v.tip_left_px.max <= 0.05
    t = r.tracker
    assert t is not None and (t.frames, t.compared) == (n, n)
    assert t.lost_mismatch == t.healthy_mismatch == 0 and t.pose_xy_px.max <= 0.05
    assert r.passed

    js = tmp_path / "rep.json"
    assert cli.main(["reprocess", str(recording), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "SAME" in out and "beam_left_px" in out and "T_3d_translation_um" in out
    assert f"{n} frame pairs reprocessed, {n} compared" in out
    import json
    assert json.loads(js.read_text())["passed"] is True

    assert cli.main(["reprocess", str(recording), "--no-tracker", "--max-frames", "5"]) == 0
    out = capsys.readouterr().out
    assert "stopped after 5 frame pairs" in out and "not run (--no-tracker)" in out


def _moved_results(src, dst, every: int = 4):
    """`src` with every `every`th vision/result recorded before its frames (a recorder that got the
    frames late): the result still matches its pair, with the calibration it was recorded after."""
    recs = list(reading.messages(src))
    order = list(range(len(recs)))
    results = [i for i, r in enumerate(recs) if r.topic.endswith("vision/result")]
    for i in results[::every]:
        stamp = protocol.decode(recs[i].data, m.VisionResult).stamp_ns
        frames = [j for j in range(i - 1, -1, -1) if recs[j].topic.endswith(("camera/left", "camera/right"))
                  and recs[j].publish_time_ns == stamp][:2]
        # never ahead of a calibration: vision published both, and one publisher's order holds
        cal = [j for j in range(i) if recs[j].topic.endswith("vision/calibration")]
        at = order.index(max(min(frames), cal[-1] + 1 if cal else 0))
        order.remove(i)
        order.insert(at, i)
    with SessionRecorder(dst, metadata={"namespace": NS}) as rec:
        for k, i in enumerate(order):
            rec.write(recs[i].topic, recs[i].data, T0_NS + 1_000 * k)
    return len(results[::every])


def test_a_real_time_recording_with_a_reset_is_reproduced(samples, tmp_path):
    """Real time: vision gets frames after the recorder did, so frames recorded before the calibration
    were processed after it; their results say calibrated and the reprocess follows vision's own
    output. Then a simulator reset (the clock goes back): hints and the tracker start afresh."""
    n = CAL_FRAMES + TREAT_FRAMES + 6
    path = _record(tmp_path / "lag.mcap", samples, lag=2, second_run=6)
    order = _order(path)
    cal_at = next(i for i, e in enumerate(order) if e[0] == "calibration")
    frames_before = {s for k, s, _ in order[:cal_at] if k == "frame"}
    late = [s for k, s, c in order[cal_at:cal_at + 8] if k == "result" and c and s in frames_before]
    assert len(late) == 2, order   # the case this test is about is in the recording
    r = rp.reprocess(path)
    assert r.clock_resets == 1 and r.vision.compared == n and r.tracker.compared == n
    assert r.vision.calibrated_mismatch == 0 and r.vision.beam_mm_um.max <= 1.0
    assert r.tracker.lost_mismatch == r.tracker.healthy_mismatch == 0
    assert r.passed

    moved = _moved_results(path, tmp_path / "moved.mcap")
    r = rp.reprocess(tmp_path / "moved.mcap", tracker=False)
    assert moved >= 6 and r.vision.compared == n and r.vision.recorded_without_frames == 0
    assert r.vision.calibrated_mismatch == 0 and r.passed


def test_a_changed_beam_detector_is_reported(recording, monkeypatch, capsys):
    real = beam_finder.detect_beam

    def shifted(*a, **kw):   # the algorithm change: every beam one pixel to the right
        b = real(*a, **kw)
        return dataclasses.replace(b, u_px=b.u_px + 1.0) if b.valid else b

    monkeypatch.setattr(beam_finder, "detect_beam", shifted)
    r = rp.reprocess(recording, tracker=False)
    v = r.vision
    assert not r.passed and v.beyond_tolerance == v.beam_left_px.n >= 8
    assert v.beam_left_px.median == pytest.approx(1.0, abs=0.05)
    assert v.worst_beam_px and v.worst_beam_px[0].diff >= 0.95
    assert cli.main(["reprocess", str(recording), "--no-tracker"]) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT" in out and f"{v.beyond_tolerance} pairs with the beam beyond 0.05 px" in out


def test_a_file_that_is_not_a_recording_exits_2(recording, tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[:300])     # cut short before its first chunk
    for path, says in ((junk, "not an MCAP file"), (cut, "no camera frames"),
                       (tmp_path / "missing.mcap", "no such file")):
        assert cli.main(["reprocess", str(path)]) == 2
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err, err


def rerecord(recording, out, fmt: str):
    """The recording's messages through a recorder storing frames as `fmt`: (the messages, its stats)."""
    from services.recorder.service import Recorder
    rec = Recorder(NS, out=out, frames=fmt)
    rec.encoder.max_backlog = 1000      # fed faster than a camera: every frame queued for its encoding
    raw = list(reading.messages(recording))
    for r in raw:
        rec.on_sample(r.topic, r.data, r.log_time_ns)
    rec.encoder.wait_idle()
    rec.close()
    return raw, rec.stats()


@pytest.mark.parametrize("fmt", ["webp", "png"])
def test_reprocess_on_compressed_frames_equals_raw(recording, tmp_path, fmt):
    """The recorder's lossless frames (its default) give the reprocess the same outputs as raw ones."""
    out = tmp_path / f"{fmt}.mcap"
    raw, st = rerecord(recording, out, fmt)
    assert st["frames_encoded"] == 2 * (CAL_FRAMES + TREAT_FRAMES) and st["frames_stored_raw"] == 0
    assert st["frame_bytes_out"] < 0.5 * st["frame_bytes_in"]
    got = list(reading.messages(out))
    assert [r.topic for r in got] == [r.topic for r in raw]       # order kept around the encoder
    for a, b in zip(raw, got):
        if a.topic.endswith(("camera/left", "camera/right")):
            fa, fb = protocol.decode(a.data, m.CameraFrame), protocol.decode(b.data, m.CameraFrame)
            assert fb.encoding == fmt and np.array_equal(fa.image(), fb.image())
        else:
            assert a.data == b.data
    want, have = rp.reprocess(recording), rp.reprocess(out)
    assert have.passed and dataclasses.asdict(have.vision) == dataclasses.asdict(want.vision)
    assert dataclasses.asdict(have.tracker) == dataclasses.asdict(want.tracker)


def test_reprocess_on_video_frames_is_within_its_tolerance(recording, tmp_path):
    """The recorder's video mode (lossy H.264): the reprocess finds the recorded beams and tips
    again within 0.1 px, the tolerance docs/performance.md states for it, at a fraction of the bytes."""
    out = tmp_path / "video.mcap"
    raw, st = rerecord(recording, out, "video")
    n = CAL_FRAMES + TREAT_FRAMES
    assert st["frames_encoded"] == 2 * n and st["frames_stored_raw"] == 0
    assert st["frame_bytes_out"] < 0.05 * st["frame_bytes_in"]
    r = rp.reprocess(out)       # the recording says its frames are video: the tolerance is 0.1 px
    v = r.vision
    assert r.tolerance_px == rp.VIDEO_TOLERANCE_PX == 0.1
    print(f"video: beam max {v.beam_left_px.max:.3f} / {v.beam_right_px.max:.3f} px, tip max "
          f"{v.tip_left_px.max:.3f} / {v.tip_right_px.max:.3f} px, {st['frame_bytes_out'] / st['frame_bytes_in']:.4f} of raw")
    assert (v.pairs, v.compared, v.without_recorded) == (n, n, 0)
    assert v.beam_valid_mismatch == v.tip_valid_mismatch == v.calibrated_mismatch == 0
    assert v.beam_left_px.n >= 8 and v.beam_left_px.max <= 0.1 and v.beam_right_px.max <= 0.1
    assert v.tip_left_px.n >= n - 2 and v.tip_left_px.max <= 0.1 and v.tip_right_px.max <= 0.1
    assert r.tracker is not None and r.tracker.lost_mismatch == r.tracker.healthy_mismatch == 0
    assert r.passed
