"""One contract for every device driver (ros2_control's hardware-interface lifecycle, our device keys).

The simulator passes all of it; the real-Micron template passes what needs no hardware: it reports
DISCONNECTED and refuses cleanly while its hardware calls are not written.
"""
from __future__ import annotations

import numpy as np
import pytest

from protocol import messages as m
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
        d.write(Commands(fire=[(m.LaserFire(stamp_ns=0, shot_id=1, target_id=0, beam_error_um=0.0), 0.0)]))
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
    active.write(Commands(enable=m.DeviceEnable(stamp_ns=0, enabled=True), goal=goal_near(p0, 0.5)))
    for _ in range(200):
        p = active.read(1_000_000).poses[-1]
    assert np.linalg.norm(p.platform_p_mm - p0.platform_p_mm) > 0.3


def test_fires_only_when_armed_and_reports_the_event(active):
    fire = (m.LaserFire(stamp_ns=0, shot_id=3, target_id=7, beam_error_um=10.0), 12.5)
    active.write(Commands(fire=[fire]))                      # not armed
    events = active.read(1_000_000).laser_events
    assert events and not events[0].fired and events[0].refusals == ["laser_not_armed"]
    active.write(Commands(laser_armed=True, fire=[fire]))
    events = [e for _ in range(5) for e in active.read(1_000_000).laser_events]
    assert [(e.fired, e.target_id, e.shot_id) for e in events] == [(True, 7, 3)] and events[0].pulse_ns == 20_000_000
    assert events[0].check_error_um == 12.5
