"""Before the vision service answers about a window it drains its inbox until the last frame of the
window and the poses that close that frame's pose mean have come: what the calibration is built from
must not depend on how far the machine's load let the inbox run. Pure: a fake node, no Zenoh."""
from __future__ import annotations

from collections import deque

import numpy as np

from protocol import messages as m
from services.vision.node import VisionNode
from services.vision.pipeline import POSE_MEAN_HALF_NS

MS = 1_000_000


class FakeNode:
    def __init__(self):
        self.handlers, self.events, self.stats, self.last_error = {}, deque(), {}, ""
        self.droppable, self.keep_ns, self.superseded, self.published = {}, {}, {}, []

    def subscribe(self, rel, cb, droppable=None, keep_ns=0, superseded=None):
        self.handlers[rel] = cb
        self.droppable[rel], self.keep_ns[rel], self.superseded[rel] = droppable, keep_ns, superseded

    def queryable(self, *_):
        pass

    def liveliness_token(self, *_):
        pass

    def publish(self, rel, msg):
        self.published.append((rel, msg))

    def next_event(self, timeout_s):
        return self.events.popleft() if self.events else None

    def dispatch(self, item):
        rel, msg = item
        self.handlers[rel](msg)


def pose(stamp_ns: int, lockstep: bool = True) -> m.AsapPose:
    return m.AsapPose(stamp_ns=stamp_ns, seq=stamp_ns // MS, platform_p_mm=np.zeros(3),
                      platform_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), handle_p_mm=np.zeros(3),
                      handle_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), frame_seq=-1, frame_stamp_ns=0,
                      lockstep=lockstep, run_id=1, answer=lockstep)


def test_drain_waits_for_the_poses_that_close_the_last_frames_mean():
    node = FakeNode()
    vision = VisionNode(node, None)
    end = 100 * MS
    vision.on_pose(pose(end))
    vision.history.last_stamp_ns = end          # the window's last frame is processed ...
    vision.awaiting_mean.append(end)            # ... but its pose mean is still open
    later = [pose(end + k * MS) for k in range(1, POSE_MEAN_HALF_NS // MS + 3)]
    node.events.extend(("device/asap/pose", p) for p in later)
    vision.drain_until(end)
    assert not vision.awaiting_mean             # the poses after the frame were taken in
    assert len(node.events) < len(later)        # and the drain stopped once they were enough


def frame(stamp_ns: int, camera: str) -> m.CameraFrame:
    return m.CameraFrame(stamp_ns=stamp_ns, seq=stamp_ns // (33 * MS), camera=camera, width_px=8, height_px=6,
                         encoding="bgr8", data=bytes(8 * 6 * 3))


def test_drain_waits_for_a_frame_triggered_at_the_windows_end():
    """The calibration scan's last trigger falls on its end stamp: the answer must wait for that frame
    even when the one before it (a period earlier) is already processed (the race seen as 74 samples
    in one run of a seed and 75 in another)."""
    node = FakeNode()
    vision = VisionNode(node, None)
    end = 2_500 * MS
    vision.on_pose(pose(end - 33 * MS))
    vision.history.last_stamp_ns = end - 33 * MS
    node.events.extend([("device/asap/pose", pose(end)), ("device/camera/left", frame(end, "left")),
                        ("device/camera/right", frame(end, "right"))])
    vision.drain_until(end)
    assert vision.history.last_stamp_ns == end


def test_in_real_time_a_pair_too_far_behind_is_dropped_whole():
    """Real time: a frame more than two periods behind the newest of its camera is dropped unprocessed, and
    its partner from the other camera with it; lockstep frames are never dropped (the controller waits
    for each)."""
    node = FakeNode()
    vision = VisionNode(node, None)
    left, right = "device/camera/left", "device/camera/right"
    vision.on_pose(pose(10 * MS))
    assert node.droppable[left](frame(33 * MS, "left")) is None    # lockstep: never dropped
    vision.on_pose(pose(20 * MS, lockstep=False))
    assert node.droppable[left](frame(33 * MS, "left")) == node.droppable[right](frame(33 * MS, "right")) == 33 * MS
    assert node.keep_ns[left] == node.keep_ns[right] == 66_800_000

    vision.on_pose(pose(70 * MS, lockstep=False))
    node.handlers[left](frame(33 * MS, "left"))                    # its half waits for the right frame ...
    node.superseded[right](frame(33 * MS, "right"))                # ... which fell too far behind
    node.superseded[left](frame(66 * MS, "left"))                  # and trigger 2's left was overtaken too
    node.handlers[right](frame(66 * MS, "right"))                  # its partner comes: dropped with it
    assert not vision.pairs.pending["left"] and not vision.pairs.pending["right"]
    assert node.stats["frames_dropped"] == 2
    assert [msg.seq for rel, msg in node.published if rel == "vision/result"] == []

    vision.on_pose(pose(100 * MS, lockstep=False))
    node.handlers[left](frame(99 * MS, "left"))                    # the newest pair is processed
    node.handlers[right](frame(99 * MS, "right"))
    assert [msg.seq for rel, msg in node.published if rel == "vision/result"] == [3]
