"""A saved calibration loaded instead of a scan (`micron session --calibration`): vision reads the frames
with it from then on, image lag included, refuses one another pipeline made, and answers a bad file with
an error rather than a crash. Pure: the fake node of the drain tests, no Zenoh."""
from __future__ import annotations

import dataclasses

import numpy as np

from orchestrator.bench.synthetic import calibration_data
from protocol import messages as m
from services.vision.calibrate import calibrate
from services.vision.node import VisionNode
from tests.vision.test_vision_drain import FakeNode


def _saved(tmp_path, algorithm="micron", lag_s=0.012):
    d = calibration_data(seed=3, n=120, detect_noise_px=0.2, asap_noise_mm=0.0)
    res = dataclasses.replace(calibrate(d.p_mm, d.R, d.tip_left_px, d.tip_right_px), image_lag_s=lag_s,
                              algorithm=algorithm)
    path = tmp_path / "calibration.json"
    res.save(path)
    return res, path


def _ask(vision, path, algorithm="micron"):
    return vision.on_request(m.VisionRequest(action="load_calibration", start_ns=0, end_ns=0, path=str(path),
                                             algorithm=algorithm))


def test_a_loaded_calibration_is_what_the_frames_are_read_with(tmp_path):
    res, path = _saved(tmp_path)
    vision = VisionNode(FakeNode(), None)
    vision.history.calibration_points = ("stale tips of an earlier scan",)
    reply = _ask(vision, path)
    assert reply.ok and reply.report["loaded_from"] == str(path)
    assert np.allclose(reply.calibration.tip_offset_mm, res.tip_offset_mm)
    assert np.allclose(vision.pipeline.M_left, res.M_left) and np.allclose(vision.pipeline.M_right, res.M_right)
    # the lag the frames are shifted by is the file's, and nothing refines matrices it has no tips for
    assert vision.history.last_calibration.image_lag_s == 0.012
    assert vision.history.calibration_points is None


def test_another_pipelines_calibration_or_a_bad_file_is_refused(tmp_path):
    _, path = _saved(tmp_path, algorithm="paper")
    vision = VisionNode(FakeNode(), None)
    reply = _ask(vision, path, "micron")
    assert not reply.ok and "paper" in reply.error and vision.calibration is None
    assert _ask(vision, path, "paper").ok
    bad = tmp_path / "bad.json"
    for text in ("{not json", '{"M_left": [[1, 2]]}', "[]"):
        bad.write_text(text)
        reply = _ask(vision, bad, "paper")
        assert not reply.ok and reply.error.startswith("load_calibration:"), (text, reply)
    reply = _ask(vision, tmp_path / "missing.json", "paper")
    assert not reply.ok and "missing.json" in reply.error
