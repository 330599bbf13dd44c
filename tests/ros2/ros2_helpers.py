"""A small session recording with the geometry of the rig: two cameras 200 mm above the slide looking
down (a calibration such as vision's DLT returns: a general 3x4 matrix, not exactly K[R|t]), a
platform pose moving at 1 kHz with a bent tool, the beam where the probe's ray meets the plane, seen
in both images with 0.15 px detection noise and triangulated as vision does, a plan, a burn and
its score. Made in a fraction of a second, so the ROS 2 tests need no simulator run."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m
from services.recorder.mcap_writer import SessionRecorder

NS = "micron/rig0"
T0_NS = 1_700_000_000_000_000_000
OFFSET_MM = np.array([-0.7, 0.1, 54.15])
FRAME_NS = 33_333_333


def _camera(C, look_at, f_px, c_px, up=(0.0, 1.0, 0.0)):
    z = np.asarray(look_at, float) - C
    z /= np.linalg.norm(z)
    x = np.cross(np.asarray(up, float) * -1.0, z)      # image u along world +x, v along world -y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    K = np.array([[f_px, 0.0, c_px[0]], [0.0, f_px, c_px[1]], [0.0, 0.0, 1.0]])
    return K @ np.hstack([R, (-R @ np.asarray(C, float))[:, None]])


def projections(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for C, c_px in (([-11.5, 0.3, 200.5], (402.0, 297.0)), ([11.5, -0.2, 199.6], (398.0, 303.0))):
        M = _camera(np.array(C), (0.0, 0.0, 0.0), 16640.0, c_px)
        M = M * (1.0 + 1e-5 * rng.standard_normal(M.shape))    # an estimate: no exact K[R|t] structure
        out.append(M / np.linalg.norm(M[2, :3]) * -3.7)        # and an arbitrary scale and sign
    return out[0], out[1]


def project(M, X):
    h = M @ np.append(X, 1.0)
    return h[:2] / h[2]


@dataclass
class Recorded:
    path: Path
    calibration: m.Calibration
    poses: list[m.AsapPose] = field(default_factory=list)
    results: list[m.VisionResult] = field(default_factory=list)


def make_recording(path: Path, n_poses: int = 200, seed: int = 0) -> Recorded:
    rng = np.random.default_rng(seed)
    M_l, M_r = projections(seed)
    cal = m.Calibration(calibration_id=1, M_left=M_l, M_right=M_r, tip_offset_mm=OFFSET_MM, theta_x_rad=0.0,
                        theta_y_rad=-0.013, l0_mm=54.16, reprojection_before_px=3.1, reprojection_after_px=0.2,
                        samples=40)
    surface = m.Surface(surface_id=1, normal=np.array([0.0, 0.0, 1.0]), point_mm=np.zeros(3),
                        axis_u=np.array([1.0, 0.0, 0.0]), axis_v=np.array([0.0, 1.0, 0.0]), inliers=30, samples=32,
                        rms_mm=0.004, H=np.eye(3))
    targets = [m.Target(target_id=i, uv_mm=np.array([u, v]), p_mm=np.array([u, v, 0.0]))
               for i, (u, v) in enumerate([(0.0, 0.0), (0.6, 0.0), (0.0, 0.6)])]
    plan = m.Plan(plan_id=1, stamp_ns=0, targets=targets, zones=[], threshold_um=100.0, surface_id=1)
    status = m.DeviceStatus(stamp_ns=0, driver="sim", state="active", enabled=True, laser_armed=False,
                            saturated=False, clock="accelerated", scenario="clamped", seed=1, detail="", reset_id=1)
    state = m.SessionState(stamp_ns=0, phase="treat", scenario="clamped", seed=1, threshold_um=100.0, planned=3,
                           burnt=0, running_mean_um=-1.0, out_dir="", detail="")
    rec = Recorded(path, cal)
    items: list[tuple[int, str, m.Message]] = [
        (0, "device/status", status), (0, "vision/calibration", cal), (0, "vision/surface", surface),
        (0, "session/plan", plan), (0, "session/state", state)]
    img = np.zeros((600, 800, 3), np.uint8)
    img[:, :, 2] = 120
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    last = None
    for i in range(n_poses):
        stamp = 1_000_000_000 + i * 1_000_000
        # the platform's +z (toward the tip) points down at the slide, tilted a little
        rot = Rotation.from_euler("xyz", [np.pi + 0.05 * np.sin(i / 40), -0.03 + 0.02 * np.cos(i / 30), 0.2])
        p = np.array([0.3 * np.sin(i / 50), 0.2 * np.cos(i / 70), 0.0]) - rot.apply(OFFSET_MM) \
            + np.array([0.0, 0.0, 0.6])              # tip 0.6 mm above the slide
        hrot = Rotation.from_euler("xyz", [np.pi + 0.01, 0.02 * np.sin(i / 60), 0.19])
        pose = m.AsapPose(stamp_ns=stamp, seq=i, platform_p_mm=p, platform_q_xyzw=rot.as_quat(),
                          handle_p_mm=p + hrot.apply([0.0, 0.0, -25.0]) + 0.1, handle_q_xyzw=hrot.as_quat(),
                          frame_seq=-1, frame_stamp_ns=0, lockstep=True, run_id=1, answer=True)
        rec.poses.append(pose)
        items.append((stamp, "device/asap/pose", pose))
        if i % 33 == 0:
            seq = i // 33
            for side in ("left", "right"):
                items.append((stamp, f"device/camera/{side}",
                              m.CameraFrame(stamp_ns=stamp, seq=seq, camera=side, width_px=800, height_px=600,
                                            encoding="jpeg", data=jpeg)))
            tip = p + rot.apply(OFFSET_MM)
            d = rot.apply(OFFSET_MM) / np.linalg.norm(OFFSET_MM)
            beam = tip + (-tip[2] / d[2]) * d
            uv_l = project(M_l, beam) + rng.normal(0, 0.15, 2)
            uv_r = project(M_r, beam) + rng.normal(0, 0.15, 2)
            X = cv2.triangulatePoints(M_l, M_r, uv_l.reshape(2, 1), uv_r.reshape(2, 1))
            beam_mm = (X[:3] / X[3]).ravel()
            vr = m.VisionResult(stamp_ns=stamp, seq=seq, beam_left_px=uv_l, beam_right_px=uv_r, beam_valid=True,
                                beam_reason="ok", beam_mm=beam_mm, tip_left_px=project(M_l, tip),
                                tip_right_px=project(M_r, tip), tip_valid=True, tip_mm=tip, calibrated=True,
                                processing_ns=2_000_000)
            rec.results.append(vr)
            items.append((stamp + 5_000_000, "vision/result", vr))
            cs = m.ControllerState(stamp_ns=stamp, program_id=3, kind="treat", done=False, target_index=0,
                                   burns_done=0, planned=3, beam_error_um=float(np.linalg.norm(beam_mm[:2]) * 1e3),
                                   d_tip_mm=0.6, armed=True, beam_mm=beam_mm, tip_mm=tip, axis=d, platform_p_mm=p,
                                   platform_q_xyzw=rot.as_quat(), program_start_ns=0, goal_mode="servo", fault="",
                                   refusals={}, burnt_ids=[])
            items.append((stamp + 6_000_000, "controller/state", cs))
            last = cs
            items.append((stamp, "device/cmd/goal",
                          m.Goal(stamp_ns=stamp, tip_mm=tip, rcm_mm=tip - 30.0 * d, offset_mm=OFFSET_MM, hold=False,
                                 commands=0)))
    end = items[-1][0] + 1_000_000
    items.append((end, "device/laser/event", m.LaserEvent(stamp_ns=end, shot_id=1, target_id=0, fired=True,
                                                          burn_id=0, pulse_ns=100_000_000, refusals=[],
                                                          check_error_um=5.0)))
    items.append((end, "device/laser/event", m.LaserEvent(stamp_ns=end, shot_id=2, target_id=1, fired=False,
                                                          burn_id=-1, pulse_ns=0, refusals=["beam_invalid"],
                                                          check_error_um=250.0)))
    score = m.Score(plan_id=1, summary={"planned": 3, "burnt": 1}, image_summary={}, postop_png="", targets=[
        m.TargetScore(target_id=0, target_mm=targets[0].p_mm, burn_mm=last.beam_mm + 0.01, burn_uv_mm=last.beam_mm[:2],
                      burnt=True, error_um=42.0, image_error_um=45.0)])
    items.append((end + 1_000_000, "scoring/result", score))
    items.append((end + 1_000_000, "sim/truth/burn", m.SimBurn(stamp_ns=end, burn_id=0, target_id=0,
                                                               center_mm=np.zeros(3), center_eye_mm=np.zeros(3),
                                                               normal_eye=np.array([0.0, 0.0, 1.0]))))
    with SessionRecorder(path, metadata={"namespace": NS}) as r:
        for stamp, rel, msg in items:
            r.write(f"{NS}/{rel}", msg.encode(), T0_NS + stamp)
        r.write(f"{NS}/session/state", b"\xc1 not msgpack", T0_NS + end + 2_000_000)
    return rec
