"""The tracker node as a real process: one pose per left frame, health by the plan, reset on clock-back."""
from __future__ import annotations

import queue
import time

import numpy as np
import zenoh

import protocol
from protocol import keys as K
from protocol import messages as m
from services import zconfig
from trk_helpers import plane_and_h, step_to_frame
from tests.conftest import service_logs


def _frames(n: int):
    from hardware_sim.world import World
    w = World.from_scenario("phantom", seed=3)
    step_to_frame(w, 0.3)
    out = []
    for _ in range(n):
        o = step_to_frame(w)
        out.append((o.stamp_ns, o.frame_index, w.render_pair()[0]))
    plane, H = plane_and_h(w)
    return out, w.truth(), plane, H


def test_tracker_node_answers_every_frame(without_acl, endpoint, launch, tmp_path):
    frames, tr, plane, H = _frames(14)
    launch(only=["tracker"])
    got: queue.Queue = queue.Queue()
    beats: queue.Queue = queue.Queue()
    with zenoh.open(zconfig.client_config(endpoint)) as s:
        s.declare_subscriber(K.key("tracker/pose"),
                             lambda x: got.put(protocol.decode(x.payload.to_bytes(), m.TrackerPose)))
        s.declare_subscriber(K.key("tracker/heartbeat"), lambda x: beats.put(1))
        beats.get(timeout=30)
        assert list(s.liveliness().get(K.key("lockstep/tracker"), timeout=5.0)), "no lockstep token"
        # block, as the device's publishers do: zenoh's default drops a 1.4 MB frame when the link is
        # congested, which a loaded machine did once (no pose for a frame that never arrived)
        put = lambda rel, msg: s.put(K.key(rel), msg.encode(), congestion_control=zenoh.CongestionControl.BLOCK)

        def send(stamp, seq, img):
            put("device/camera/left", m.CameraFrame(stamp_ns=stamp, seq=seq, camera="left", width_px=800,
                                                    height_px=600, encoding="bgr8", data=img.tobytes()))
            try:
                p = got.get(timeout=20)
            except queue.Empty:
                raise AssertionError(f"no pose for frame {seq}\n{service_logs(tmp_path)}")
            assert (p.seq, p.stamp_ns) == (seq, stamp)
            return p

        put("vision/calibration", m.Calibration(
            calibration_id=1, M_left=tr.M_left, M_right=tr.M_right, tip_offset_mm=np.array([0, 0, 54.0]),
            theta_x_rad=0.0, theta_y_rad=0.0, l0_mm=54.0, reprojection_before_px=1.0, reprojection_after_px=1.0,
            samples=10))
        put("vision/surface", m.Surface(surface_id=5, normal=plane.normal, point_mm=plane.point_mm, axis_u=plane.axis_u,
                                        axis_v=plane.axis_v, inliers=10, samples=10, rms_mm=0.01, H=H))
        time.sleep(0.3)
        before = [send(*f) for f in frames[:4]]
        assert not any(p.healthy for p in before)                   # no plan yet: nothing to fire on
        assert all(np.allclose(p.T_3d, np.eye(4)) for p in before)
        plan_ns = frames[3][0] + 5_000_000
        put("session/plan", m.Plan(plan_id=1, stamp_ns=plan_ns, targets=[
            m.Target(target_id=0, uv_mm=np.zeros(2), p_mm=plane.point_mm)], zones=[], threshold_um=100.0, surface_id=5))
        time.sleep(0.3)
        after = [send(*f) for f in frames[4:10]]
        assert all(p.healthy and not p.lost for p in after)
        assert all(0.0 <= p.quality <= 1.0 and p.processing_ns > 0 for p in after)
        # a simulator reset: the clock goes back, and the old plan no longer holds
        t0 = frames[0][0]
        again = [send(stamp - t0, seq - frames[0][1], img) for stamp, seq, img in frames[10:14]]
        assert not any(p.healthy for p in again)
        assert all(np.allclose(p.T_3d, np.eye(4)) for p in again)
