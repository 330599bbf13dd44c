"""Node.subscribe(droppable=..., keep_ns=...): a node that fell behind drops the messages it may drop that
are more than keep_ns behind the last to arrive, counts them and hands them to its `superseded`
bookkeeping; every other message, and the order of what is handled, stay as they were. Pure: a fake
zenoh session, the node's own inbox."""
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


def _poses(node, session, *ms_lockstep):
    cb = session.callbacks[node.key("device/asap/pose")]
    for ms, lockstep in ms_lockstep:
        cb(_Sample(node.key("device/asap/pose"), _pose(ms, lockstep=lockstep)))


def test_a_backlog_of_real_time_poses_is_cut_to_the_recent_past(monkeypatch):
    session = _Session()
    monkeypatch.setattr(node_mod.zconfig, "open_client", lambda connect=None, identity=None: session)
    node = node_mod.Node("controller")
    handled, dropped = [], []
    try:
        node.subscribe("device/asap/pose", lambda p: handled.append(("pose", p.seq)),
                       droppable=lambda p: None if p.lockstep else p.stamp_ns, keep_ns=2_000_000,
                       superseded=lambda p: dropped.append(p.seq))
        node.subscribe("device/laser/event", lambda e: handled.append(("event", e.stamp_ns // 1_000_000)))
        event_cb = session.callbacks[node.key("device/laser/event")]

        # the node was busy while six poses and an event came: the poses more than 2 ms behind the last
        # are dropped, the event is handled in its place
        _poses(node, session, (1, False), (2, False))
        event_cb(_Sample(node.key("device/laser/event"), _event(2)))
        _poses(node, session, (3, False), (4, False), (5, False), (6, False))
        _drain(node)
        assert handled == [("event", 2), ("pose", 4), ("pose", 5), ("pose", 6)]
        assert dropped == [1, 2, 3]
        assert node.stats["superseded"] == {"device/asap/pose": 3}

        # a node that keeps up drops nothing
        handled.clear()
        for ms in (7, 8, 12):
            _poses(node, session, (ms, False))
            _drain(node)
        assert handled == [("pose", 7), ("pose", 8), ("pose", 12)]

        # lockstep poses are each handled, however many wait
        handled.clear()
        _poses(node, session, (13, True), (14, True), (30, True))
        _drain(node)
        assert handled == [("pose", 13), ("pose", 14), ("pose", 30)]

        # a reset sends the clock back: the new run's poses are not behind the old run's
        handled.clear()
        _poses(node, session, (40, False), (1, False), (2, False))
        _drain(node)
        assert handled == [("pose", 40), ("pose", 1), ("pose", 2)]
        assert node.stats["superseded"] == {"device/asap/pose": 3} and dropped == [1, 2, 3]
    finally:
        node.close()
