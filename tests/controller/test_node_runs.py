"""The controller node tells the device clock's runs apart by AsapPose.run_id: a program sent for
a new run waits for that run's first pose instead of starting on the old run and being lost with
it (lockstep would then wait for it forever). Pure: a fake node, no Zenoh."""
from __future__ import annotations

import threading
from collections import deque

import numpy as np

from protocol import messages as m
from services.controller.node import ControllerNode


class FakeNode:
    """What ControllerNode uses of services.node.Node; `events` is its inbox, in order."""

    def __init__(self):
        self.handlers: dict = {}
        self.events: deque = deque()
        self.published: list = []
        self.stop_event = threading.Event()
        self.stats: dict = {}
        self.last_error = ""

    def subscribe(self, rel, handler, **kw):
        self.handlers[rel] = handler

    def key(self, rel):
        return f"micron/rig0/{rel}"

    def liveliness_token(self, rel):
        pass

    def watch_liveliness(self, rel, handler):
        pass

    def publish(self, rel, msg):
        self.published.append((rel, msg))

    def next_event(self, timeout_s):
        if not self.events:
            raise AssertionError("the controller waits for a message the test does not send")
        rel, msg = self.events.popleft()
        return rel, msg, self.handlers[rel]

    def dispatch(self, item):
        item[2](item[1])


def pose(run_id: int, stamp_ms: int, answer: bool = True) -> m.AsapPose:
    return m.AsapPose(stamp_ns=stamp_ms * 1_000_000, seq=stamp_ms, platform_p_mm=np.zeros(3),
                      platform_q_xyzw=np.array([1.0, 0.0, 0.0, 0.0]), handle_p_mm=np.zeros(3),
                      handle_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), frame_seq=-1, frame_stamp_ns=0,
                      lockstep=True, run_id=run_id, answer=answer)


def hold(program_id: int, run_id: int) -> m.ControllerProgram:
    wp = m.Waypoint(t_s=0.0, tip_mm=np.array([0.0, 0.0, -54.0]), rcm_mm=np.array([0.0, 0.0, -50.0]))
    return m.ControllerProgram(program_id=program_id, kind="hold", waypoints=[wp], targets_mm=np.zeros((0, 3)),
                               target_ids=np.zeros(0, np.int64), threshold_um=0.0, d_lim_mm=3.0,
                               rcm_mm=np.zeros(3), mode="automated", rate_hz=0.0, zones=[], tracking=False,
                               calibration_id=-1, surface_id=-1, operator_enable=False, run_id=run_id)


def test_a_program_for_the_next_run_waits_for_its_first_pose():
    fake = FakeNode()
    c = ControllerNode(fake, {})
    c.on_pose(pose(run_id=1, stamp_ms=1, answer=False))   # run 1, idle
    # the session reset the world (run 2) and sent a program for it; the program overtakes the new
    # run's first pose on the way to the controller, which is waiting at run 1's answer tick
    fake.events.extend([("controller/cmd", hold(7, run_id=2)), ("device/asap/pose", pose(run_id=2, stamp_ms=1))])
    c.on_pose(pose(run_id=1, stamp_ms=2))
    while fake.events:                                    # whatever the wait left undelivered
        rel, msg = fake.events.popleft()
        fake.handlers[rel](msg)
    # started on run 2's first pose (started on run 1's, the reset would drop it: a lockstep hang)
    assert c.program_msg is not None and c.program_msg.program_id == 7
    assert c.program_start_ns == 1_000_000 and c.run_id == 2
    # a late pose of run 1 is not this clock's: nothing resets, the program runs on
    c.on_pose(pose(run_id=1, stamp_ms=3))
    assert c.run_id == 2 and c.program_msg.program_id == 7 and c.last_stamp == 1_000_000
    # and a program still addressed to run 1 is dropped, not queued
    c.on_program(hold(8, run_id=1))
    assert not c.queued


def rt_pose(stamp_ms: int, lockstep: bool, frame_seq: int) -> m.AsapPose:
    p = pose(run_id=1, stamp_ms=stamp_ms, answer=False)
    p.lockstep, p.frame_seq = lockstep, frame_seq
    return p


def vision_result(seq: int, stamp_ms: int) -> m.VisionResult:
    return m.VisionResult(stamp_ns=stamp_ms * 1_000_000, seq=seq, beam_left_px=np.zeros(2), beam_right_px=np.zeros(2),
                          beam_valid=False, beam_reason="not_found", beam_mm=np.zeros(3), tip_left_px=np.zeros(2),
                          tip_right_px=np.zeros(2), tip_valid=False, tip_mm=np.zeros(3), calibrated=False,
                          processing_ns=1, burns=[])


def tracker_pose(seq: int, stamp_ms: int) -> m.TrackerPose:
    return m.TrackerPose(stamp_ns=stamp_ms * 1_000_000, seq=seq, T_3d=np.eye(4), pose_2d=np.zeros(3), quality=1.0,
                         lost=False, healthy=True, processing_ns=1)


def test_in_real_time_a_frame_whose_result_will_not_come_does_not_stall_the_later_ones():
    """Vision drops frames when it falls behind in real time: the later frames' results are applied
    without waiting for the dropped ones'."""
    fake = FakeNode()
    c = ControllerNode(fake, {})
    c.present.add("vision")
    for stamp_ms, seq in ((1, 0), (34, 1), (67, 2)):
        c.on_pose(rt_pose(stamp_ms, lockstep=False, frame_seq=seq))
    c.on_vision(vision_result(2, 67))
    c.on_pose(rt_pose(68, lockstep=False, frame_seq=2))
    assert not c.frames and not c.vision
    assert c.core.inputs.frame_stamp == 67_000_000                 # frame 2's result was applied


def test_in_real_time_the_tracker_result_after_the_vision_result_of_a_frame_is_applied():
    """Vision and the tracker answer a frame at their own pace: in real time each result is applied as it
    comes (the frame used to be taken with its first result, and the other result never applied)."""
    fake = FakeNode()
    c = ControllerNode(fake, {})
    c.present.update({"vision", "tracker"})
    c.on_pose(rt_pose(1, lockstep=False, frame_seq=0))
    c.on_vision(vision_result(0, 1))
    c.on_pose(rt_pose(2, lockstep=False, frame_seq=0))
    assert c.core.inputs.frame_stamp == 1_000_000
    c.on_tracker(tracker_pose(0, 1))
    c.on_pose(rt_pose(3, lockstep=False, frame_seq=0))
    assert c.core.inputs.tracker_stamp_ns == 1_000_000
    c.on_tracker(tracker_pose(2, 67))
    c.on_tracker(tracker_pose(1, 34))                              # out of order: the newer one stands
    c.on_pose(rt_pose(68, lockstep=False, frame_seq=2))
    assert c.core.inputs.tracker_stamp_ns == 67_000_000 and not c.tracker
