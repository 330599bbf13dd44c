"""One contract for every device driver (ros2_control's hardware-interface lifecycle, our device keys).

The simulator passes all of it; the real-Micron template passes what needs no hardware: it reports
DISCONNECTED and refuses cleanly while its hardware calls are not written.
"""
from __future__ import annotations

import numpy as np
import pytest

from protocol import messages as m
from services.device.core import CommandBuffer, fire_refusals
from services.device.driver import Commands, DriverError, Result, State, make_driver
from services.device.drivers.micron_template import MicronDriver

CONFIG = {"scenario": "clamped", "seed": 2}
HARDWARE_DRIVERS = ["sim"]          # drivers that run here: the full contract
ALL_DRIVERS = ["sim", "micron"]     # drivers that must at least behave while unconnected


def goal_near(pose: m.AsapPose, dx_mm: float) -> m.Goal:
    from scipy.spatial.transform import Rotation
    R = Rotation.from_quat(pose.platform_q_xyzw).as_matrix()
    off = np.array([0.0, 0.0, 54.0])
    tip = pose.platform_p_mm + R @ off
    axis = R @ off / 54.0
    return m.Goal(stamp_ns=pose.stamp_ns, tip_mm=tip + [dx_mm, 0, 0], rcm_mm=tip - 17.0 * axis, offset_mm=off, hold=False, commands=0)


@pytest.fixture(params=HARDWARE_DRIVERS)
def active(request):
    d = make_driver(request.param)
    assert d.configure(CONFIG) is Result.OK
    assert d.activate() is Result.OK
    yield d
    d.finalize()


@pytest.mark.parametrize("name", ALL_DRIVERS)
def test_lifecycle_refuses_out_of_order_calls(name):
    d = make_driver(name)
    assert d.state is State.UNCONFIGURED
    assert d.activate() is Result.ERROR and "not allowed" in d.detail      # activate before configure
    with pytest.raises(DriverError):
        d.read(1_000_000)                                                    # read while not active
    with pytest.raises(DriverError):
        d.write(Commands())
    d.finalize()
    assert d.state is State.FINALIZED
    assert d.configure(CONFIG) is Result.ERROR                               # nothing after finalize


def test_template_reports_not_connected_and_refuses_cleanly():
    d = MicronDriver()
    assert d.configure({}) is Result.ERROR
    assert d.state is State.DISCONNECTED and d.detail.startswith("not connected")
    assert d.activate() is Result.ERROR
    with pytest.raises(DriverError):
        d.write(Commands(fire=[m.LaserFire(stamp_ns=0, target_id=0, beam_error_um=0.0, conditions={})]))
    st = d.status("external")
    assert st.state == "disconnected" and st.driver == "micron" and not st.laser_armed
    assert "disconnected" in m.DeviceStatus.from_wire(st.to_wire()).detail   # the last refusal says why


def test_reads_give_the_device_keys_at_their_rates(active):
    poses, frames = [], []
    for _ in range(200):
        active.write(Commands())
        r = active.read(1_000_000)
        poses += r.poses
        frames += r.frames
    stamps = [p.stamp_ns for p in poses]
    assert len(poses) == 200 and all(b - a == 1_000_000 for a, b in zip(stamps, stamps[1:]))   # 1 kHz
    assert 5 <= len(frames) <= 7                                                               # 30 Hz
    for left, right in frames:
        assert (left.camera, right.camera) == ("left", "right") and left.seq == right.seq
        assert left.stamp_ns == right.stamp_ns and left.image().shape == (600, 800, 3)
    for p in poses:  # every message the driver hands out fits its schema
        m.AsapPose.from_wire(p.to_wire())


def test_goal_moves_the_tool_only_when_enabled(active):
    p0 = active.read(1_000_000).poses[-1]
    active.write(Commands(goal=goal_near(p0, 0.5)))
    for _ in range(100):
        p = active.read(1_000_000).poses[-1]
    assert np.linalg.norm(p.platform_p_mm - p0.platform_p_mm) < 0.05        # disabled: stays put
    active.write(Commands(enable=m.DeviceEnable(stamp_ns=0, enabled=True, laser_armed=False, source="t"),
                          goal=goal_near(p0, 0.5)))
    for _ in range(200):
        p = active.read(1_000_000).poses[-1]
    assert np.linalg.norm(p.platform_p_mm - p0.platform_p_mm) > 0.3


def test_fires_only_when_armed_and_reports_the_event(active):
    fire = m.LaserFire(stamp_ns=0, target_id=7, beam_error_um=10.0,
                       conditions={c: True for c in m.FIRE_CONDITIONS})
    active.write(Commands(fire=[fire]))                      # not armed
    events = active.read(1_000_000).laser_events
    assert events and not events[0].fired and events[0].refusals == ["laser_not_armed"]
    active.write(Commands(enable=m.DeviceEnable(stamp_ns=0, enabled=True, laser_armed=True, source="t"), fire=[fire]))
    events = [e for _ in range(5) for e in active.read(1_000_000).laser_events]
    assert [(e.fired, e.target_id) for e in events] == [(True, 7)] and events[0].pulse_ns == 20_000_000


def test_the_device_node_refuses_fires_missing_a_condition():
    buf = CommandBuffer()
    buf.enable(m.DeviceEnable(stamp_ns=0, enabled=True, laser_armed=True, source="t"))
    full = {c: True for c in m.FIRE_CONDITIONS}
    for cond, reason in m.FIRE_CONDITIONS.items():
        conds = dict(full)
        del conds[cond]          # a missing condition counts as false: fail closed
        assert fire_refusals(m.LaserFire(stamp_ns=0, target_id=1, beam_error_um=0, conditions=conds), True) == [reason]
        conds[cond] = False
        buf.fire(m.LaserFire(stamp_ns=0, target_id=1, beam_error_um=0, conditions=conds), 5)
    cmds, refused = buf.take()
    assert not cmds.fire and len(refused) == len(m.FIRE_CONDITIONS)
    assert fire_refusals(m.LaserFire(stamp_ns=0, target_id=1, beam_error_um=0, conditions=full), False) == ["laser_not_armed"]
    # disarming drops what was queued before it
    buf.fire(m.LaserFire(stamp_ns=0, target_id=2, beam_error_um=0, conditions=full), 6)
    buf.enable(m.DeviceEnable(stamp_ns=0, enabled=True, laser_armed=False, source="t"))
    assert not buf.take()[0].fire


def test_a_session_disarm_vetoes_a_controller_arm_that_crosses_it():
    """An abort's disarm from the orchestrator holds against a controller arm sent before the
    controller heard of the abort (the keys travel apart), until the orchestrator re-arms."""
    full = {c: True for c in m.FIRE_CONDITIONS}
    fire = lambda tid: m.LaserFire(stamp_ns=0, target_id=tid, beam_error_um=0, conditions=full)
    buf = CommandBuffer()
    buf.enable(m.DeviceEnable(stamp_ns=0, enabled=True, laser_armed=True, source="controller"))
    assert buf.laser_armed                      # no orchestrator: the permission starts granted
    buf.enable(m.DeviceEnable(stamp_ns=1, enabled=False, laser_armed=False, source="orchestrator: abort command"))
    buf.enable(m.DeviceEnable(stamp_ns=2, enabled=True, laser_armed=True, source="controller"))
    assert not buf.laser_armed
    buf.fire(fire(1), 3)
    cmds, refused = buf.take()
    assert not cmds.fire and refused[0].refusals == ["laser_not_armed"]
    assert cmds.enable.laser_armed is False     # the driver is told the effective state
    assert buf.received.get(1) is None          # the session's message is not a counted tick command
    buf.enable(m.DeviceEnable(stamp_ns=4, enabled=True, laser_armed=True, source="orchestrator: treat"))
    assert buf.laser_armed                      # the controller still asks: armed again
    buf.enable(m.DeviceEnable(stamp_ns=5, enabled=True, laser_armed=False, source="controller"))
    assert not buf.laser_armed
