"""Node.subscribe(newest=...): a node that fell behind handles only the newest of the messages it may
drop, counts the others and hands them to its `superseded` bookkeeping; every other message, and the
order of what is handled, stay as they were. Pure: a fake zenoh session, the node's own inbox."""
from __future__ import annotations

import numpy as np

from protocol import messages as m
from services import node as node_mod


class _Payload:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, key: str, msg):
        self.key_expr = key
        self.payload = _Payload(msg.encode())


class _Session:
    """Keeps each subscription's callback, so the test plays zenoh's threads."""

    def __init__(self):
        self.callbacks: dict[str, object] = {}

    def declare_subscriber(self, key, cb, **kw):
        self.callbacks[key] = cb
        return self

    def declare_token(self, key):
        return self

    def liveliness(self):
        return self

    def undeclare(self):
        pass

    def close(self):
        pass


def _pose(ms: int, lockstep: bool, frame_seq: int = -1) -> m.AsapPose:
    return m.AsapPose(stamp_ns=ms * 1_000_000, seq=ms, platform_p_mm=np.zeros(3),
                      platform_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), handle_p_mm=np.zeros(3),
                      handle_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), frame_seq=frame_seq, frame_stamp_ns=0,
                      lockstep=lockstep, run_id=1, answer=lockstep)


def _event(ms: int) -> m.LaserEvent:
    return m.LaserEvent(stamp_ns=ms * 1_000_000, shot_id=1, target_id=0, fired=False, burn_id=-1, pulse_ns=0,
                        refusals=["laser_not_armed"], check_error_um=-1.0)


def _drain(node) -> None:
    while (item := node.next_event(0)) is not None:
        node.dispatch(item)


def test_a_backlog_of_real_time_poses_is_handled_as_its_newest(monkeypatch):
    session = _Session()
    monkeypatch.setattr(node_mod.zconfig, "open_client", lambda connect=None, identity=None: session)
    node = node_mod.Node("controller")
    handled, dropped = [], []
    try:
        node.subscribe("device/asap/pose", lambda p: handled.append(("pose", p.seq)),
                       newest=lambda p: not p.lockstep, superseded=lambda p: dropped.append(p.seq))
        node.subscribe("device/laser/event", lambda e: handled.append(("event", e.stamp_ns // 1_000_000)))
        pose_cb = session.callbacks[node.key("device/asap/pose")]
        event_cb = session.callbacks[node.key("device/laser/event")]

        # the node was busy while four poses and an event came: the event is handled in its place,
        # the poses before the newest are not
        for ms in (1, 2):
            pose_cb(_Sample(node.key("device/asap/pose"), _pose(ms, lockstep=False)))
        event_cb(_Sample(node.key("device/laser/event"), _event(2)))
        for ms in (3, 4):
            pose_cb(_Sample(node.key("device/asap/pose"), _pose(ms, lockstep=False)))
        _drain(node)
        assert handled == [("event", 2), ("pose", 4)]
        assert dropped == [1, 2, 3]
        assert node.stats["superseded"] == {"device/asap/pose": 3}

        # a node that keeps up drops nothing
        handled.clear()
        for ms in (5, 6):
            pose_cb(_Sample(node.key("device/asap/pose"), _pose(ms, lockstep=False)))
            _drain(node)
        assert handled == [("pose", 5), ("pose", 6)]

        # lockstep poses are each handled, however many wait
        handled.clear()
        for ms in (7, 8, 9):
            pose_cb(_Sample(node.key("device/asap/pose"), _pose(ms, lockstep=True)))
        _drain(node)
        assert handled == [("pose", 7), ("pose", 8), ("pose", 9)]
        assert node.stats["superseded"] == {"device/asap/pose": 3} and dropped == [1, 2, 3]
    finally:
        node.close()

