"""Rerun opens the ROS 2 export: `rerun mcap convert` turns its TF into Transform3D, its PoseStamped into
poses, its CompressedImage into images and its CameraInfo into pinholes. rerun-sdk is not a
dependency (README, Dependencies): the test runs where a `rerun` CLI is on PATH or in MICRON_RERUN
and says it is skipped elsewhere."""
from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest

from orchestrator.cli import main as micron
from tests.ros2.ros2_helpers import make_recording

RERUN = os.environ.get("MICRON_RERUN") or shutil.which("rerun")


@pytest.mark.skipif(RERUN is None, reason="no rerun CLI (pip install rerun-sdk, or MICRON_RERUN=path)")
def test_rerun_converts_the_ros2_export_into_3d_and_images(tmp_path):
    rec = make_recording(tmp_path / "session.mcap", n_poses=50)
    assert micron(["export", "--ros2", str(rec.path), str(tmp_path / "ros2.mcap")]) == 0
    subprocess.run([RERUN, "mcap", "convert", str(tmp_path / "ros2.mcap"), "-o", str(tmp_path / "out.rrd")],
                   check=True, capture_output=True, timeout=120)
    out = subprocess.run([RERUN, "rrd", "print", "-v", str(tmp_path / "out.rrd")], check=True,
                         capture_output=True, text=True, timeout=120).stdout
    rows = {}   # (entity, archetype) -> rows
    for n, entity, cols in re.findall(r"with (\d+) rows .* - (\S+) - data columns: \[(.*)\]", out):
        for arch in set(re.findall(r"@(\w+):", cols)):
            rows[(entity, arch)] = rows.get((entity, arch), 0) + int(n)
    P = "/micron/rig0"
    assert rows[("/tf", "Transform3D")] == 3 * 50                  # handle, platform, tip per pose
    assert rows[("/tf_static", "Transform3D")] >= 2                 # the cameras (and the surface)
    assert rows[(f"{P}/platform/measured_cp", "InstancePoses3D")] == 50
    assert rows[(f"{P}/camera/left/image/compressed", "EncodedImage")] == len(rec.results)
    assert rows[(f"{P}/camera/left/camera_info", "Pinhole")] == len(rec.results)
