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


def test_the_controller_keeps_the_frames_of_the_poses_it_drops():
    """A real-time pose dropped too far behind keeps its frame trigger, so its vision result is still applied."""
    c = ControllerNode(FakeNode(), {})
    c.on_pose(rt_pose(1, lockstep=False, frame_seq=0))
    c.on_superseded_pose(rt_pose(2, lockstep=False, frame_seq=1))
    c.on_superseded_pose(rt_pose(3, lockstep=False, frame_seq=1))   # the same frame: once
    c.on_pose(rt_pose(4, lockstep=False, frame_seq=2))
    assert [seq for seq, _ in c.frames] == [0, 1, 2]
    other_run = rt_pose(5, lockstep=False, frame_seq=3)
    other_run.run_id = 2                                          # a reset's pose: the next tick's to take
    c.on_superseded_pose(other_run)
    assert [seq for seq, _ in c.frames] == [0, 1, 2]


def test_in_real_time_a_frame_whose_result_will_not_come_does_not_stall_the_later_ones():
    """Results leave vision in frame order: once a later frame's result is here, an earlier one's will not
    come (dropped in real time, or lost), and the later results are applied instead of waiting forever."""
    fake = FakeNode()
    c = ControllerNode(fake, {})
    c.present.add("vision")
    c.on_pose(rt_pose(1, lockstep=False, frame_seq=0))
    c.on_pose(rt_pose(34, lockstep=False, frame_seq=1))
    c.on_pose(rt_pose(67, lockstep=False, frame_seq=2))
    c.apply_results(67_000_000, lockstep=False)
    assert [seq for seq, _ in c.frames] == [0, 1, 2]               # nothing came yet: they wait
    c.on_vision(m.VisionResult(stamp_ns=67_000_000, seq=2, beam_left_px=np.zeros(2), beam_right_px=np.zeros(2),
                               beam_valid=False, beam_reason="not_found", beam_mm=np.zeros(3),
                               tip_left_px=np.zeros(2), tip_right_px=np.zeros(2), tip_valid=False,
                               tip_mm=np.zeros(3), calibrated=False, processing_ns=1, burns=[]))
    c.apply_results(68_000_000, lockstep=False)
    assert not c.frames and not c.vision
    assert fake.stats["results_missing"] == 2
    assert c.core.inputs.frame_stamp == 67_000_000                 # frame 2's result was applied
