"""The device's own laser safety (services/device/safety.py, core.py), without Zenoh: the arming
leases in device time, the two channels, and the re-check of every shot from the device's own pose."""
from __future__ import annotations

import numpy as np
import pytest

from protocol import messages as m
from services.device.core import CommandBuffer
from services.device.safety import ARM_LEASE_NS, ARM_MAX_AGE_NS, FIRE_MAX_AGE_NS, PERMIT_LEASE_NS, Safety

MS = 1_000_000
T0 = 10_000 * MS


def pose(x_mm: float = 0.0, stamp: int = T0) -> m.AsapPose:
    # probe along +z: tip at (x, 0, 54), the beam meets the plane z = 57 at (x, 0, 57)
    return m.AsapPose(stamp_ns=stamp, seq=0, platform_p_mm=np.array([x_mm, 0.0, 0.0]),
                      platform_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), handle_p_mm=np.zeros(3),
                      handle_q_xyzw=np.array([0.0, 0.0, 0.0, 1.0]), frame_seq=-1, frame_stamp_ns=0,
                      lockstep=False, run_id=-1, answer=True)


def plan(tracking: bool = False, tolerance_um: float = 100.0) -> m.DevicePlan:
    return m.DevicePlan(plan_id=4, tip_offset_mm=np.array([0.0, 0.0, 54.0]), plane_normal=np.array([0.0, 0.0, 1.0]),
                        plane_point_mm=np.array([0.0, 0.0, 57.0]), target_ids=np.array([0, 1, 2], np.int64),
                        targets_mm=np.array([[0.0, 0.0, 57.0], [1.0, 0.0, 57.0], [2.0, 0.0, 57.0]]),
                        zones=[m.Zone(center_mm=np.array([2.0, 0.0, 57.0]), radius_mm=0.5)],
                        tolerance_um=tolerance_um, tracking=tracking)


def permit(grant: int = 1, ok: bool = True, enable: bool = True) -> m.SessionPermit:
    return m.SessionPermit(stamp_ns=0, grant_id=grant, permitted=ok, operator_enable=enable, reason="t")


def arm(ok: bool = True, stamp: int = T0) -> m.ArmRequest:
    return m.ArmRequest(stamp_ns=stamp, armed=ok, program_id=1)    # the pose tick it answers


def fire(shot: int, target: int = 0, stamp: int = T0) -> m.LaserFire:
    return m.LaserFire(stamp_ns=stamp, shot_id=shot, target_id=target, beam_error_um=0.0)


def armed_safety() -> Safety:
    s = Safety()
    s.on_plan(plan())
    s.on_pose(pose())
    s.on_permit(permit(), T0)
    s.on_arm(arm(stamp=T0), T0)
    assert s.armed
    return s


def test_permit_starts_denied_and_both_channels_are_needed():
    s = Safety()
    assert not s.update(T0) and s.arming_refusals() == ["permit_denied", "arm_not_requested", "operator_enable_released"]
    s.on_arm(arm(stamp=T0), T0)
    assert not s.armed                       # the controller alone cannot arm
    s.on_arm(arm(False), T0)
    s.on_permit(permit(), T0)
    assert not s.armed                       # nor the session alone
    s.on_arm(arm(stamp=T0), T0)
    assert s.armed
    s2 = Safety()
    s2.on_permit(permit(enable=False), T0)
    s2.on_arm(arm(stamp=T0), T0)
    assert not s2.armed and s2.arming_refusals() == ["operator_enable_released"]


def test_arm_request_is_a_50_ms_lease_in_device_time():
    s = armed_safety()
    assert s.update(T0 + ARM_LEASE_NS)                    # exactly 50 ms: still current
    assert not s.update(T0 + ARM_LEASE_NS + 1)            # a nanosecond later: lapsed
    assert "arm request lapsed" in s.reason
    s.on_arm(arm(stamp=T0 + 60 * MS), T0 + 60 * MS)                         # the controller's renewal re-arms it
    assert s.armed


def test_permit_lapses_after_500_ms_and_its_renewals_never_revive_it():
    s = armed_safety()
    for t in range(20, 501, 20):                          # the controller keeps renewing
        s.on_arm(arm(stamp=T0 + t * MS), T0 + t * MS)
    assert s.update(T0 + PERMIT_LEASE_NS)
    s.on_arm(arm(stamp=T0 + 510 * MS), T0 + 510 * MS)
    assert not s.armed and "permit lapsed" in s.reason
    s.on_permit(permit(grant=1), T0 + 520 * MS)           # the old grant comes back (a link that returned)
    assert not s.armed and s.revivals_refused == 1
    s.on_permit(permit(grant=2), T0 + 530 * MS)           # only a new grant arms again
    assert s.armed


def test_a_withdrawn_grant_is_dead_and_withdrawal_wins_at_once():
    s = armed_safety()
    s.on_permit(permit(ok=False), T0 + 1 * MS)
    assert not s.armed and "withdrawn" in s.reason
    s.on_permit(permit(grant=1), T0 + 2 * MS)
    s.on_arm(arm(stamp=T0 + 2 * MS), T0 + 2 * MS)
    assert not s.armed


def test_forged_fire_without_arming_is_refused():
    buf = CommandBuffer()
    buf.safety.on_plan(plan())
    buf.safety.on_pose(pose())
    buf.fire(fire(1), T0)
    cmds, refused = buf.take(T0)
    assert not cmds.fire and refused[0].refusals[:2] == ["permit_denied", "arm_not_requested"]
    assert buf.safety.refusals["permit_denied"] == 1


@pytest.mark.parametrize("shot,stamp,reason", [
    (1, T0 - FIRE_MAX_AGE_NS - 1, "stale_shot"),
    (1, T0 + 1, "shot_from_future"),
    (0, T0, None),
])
def test_stamps_are_judged_on_the_device_clock(shot, stamp, reason):
    s = armed_safety()
    c = s.check(fire(shot, stamp=stamp), T0)
    assert c.refusals == ([reason] if reason else [])


def test_duplicate_late_and_burnt_shots_are_refused():
    s = armed_safety()
    assert s.check(fire(5), T0).refusals == []
    s.fired(0)
    assert s.check(fire(5), T0).refusals == ["duplicate_shot", "target_already_burnt"]
    assert s.check(fire(4, target=0), T0).refusals == ["duplicate_shot", "target_already_burnt"]
    assert s.check(fire(6, target=9), T0).refusals == ["target_not_in_plan"]
    assert s.refusals["duplicate_shot"] == 2


def test_no_plan_no_shot():
    s = Safety()
    s.on_pose(pose())
    s.on_permit(permit(), T0)
    s.on_arm(arm(stamp=T0), T0)
    assert s.check(fire(1), T0).refusals == ["no_plan"]


def test_the_beam_from_the_devices_own_pose_must_be_on_the_target():
    s = armed_safety()
    c = s.check(fire(1), T0)
    assert c.refusals == [] and c.error_um == pytest.approx(0.0, abs=1e-6)
    s.on_pose(pose(0.15))                                 # the probe moved 150 um since the decision
    c = s.check(fire(2), T0)
    assert c.refusals == ["beam_off_target"] and c.error_um == pytest.approx(150.0, abs=1e-6)
    s.on_pose(pose(1.95))                                 # aimed at target 2, but inside the fovea zone
    c = s.check(fire(3, target=2), T0)
    assert c.refusals == ["in_avoidance_zone"]


def test_tracking_moves_the_plan_with_the_eye_and_needs_a_fresh_healthy_tracker():
    s = armed_safety()
    s.on_plan(plan(tracking=True))
    assert s.check(fire(1), T0).refusals == ["tracker_unhealthy"]
    T = np.eye(4)
    T[0, 3] = 0.5                                          # the eye moved 0.5 mm in x since the plan
    s.on_tracker(m.TrackerPose(stamp_ns=T0 - 10 * MS, seq=1, T_3d=T, pose_2d=np.zeros(3), quality=1.0, lost=False,
                               healthy=True, processing_ns=0))
    assert s.check(fire(2), T0).refusals == ["beam_off_target"]    # aimed where the target was
    s.on_pose(pose(0.5))
    assert s.check(fire(3), T0).refusals == []
    assert s.check(fire(4, target=1), T0 + 200 * MS).refusals[-1] == "tracker_unhealthy"   # stale transform


def test_a_disarm_drops_the_shots_queued_before_it():
    buf = CommandBuffer()
    for msg in (plan(),):
        buf.safety.on_plan(msg)
    buf.safety.on_pose(pose())
    buf.permit(permit(), T0)
    buf.arm(arm(stamp=T0), T0)
    buf.fire(fire(1), T0)
    assert len(buf.pending.fire) == 1
    buf.permit(permit(ok=False), T0)                       # an abort crosses the shot
    cmds, refused = buf.take(T0)
    assert not cmds.fire and cmds.laser_armed is False
    assert refused[0].refusals == ["permit_denied", "operator_enable_released"]
    assert buf.received.get(T0) == 2                       # the arm request and the fire: counted tick commands


def test_driver_is_told_only_on_a_change_and_leases_lapse_at_the_tick():
    buf = CommandBuffer()
    buf.permit(permit(), T0)
    buf.arm(arm(stamp=T0), T0)
    assert buf.take(T0)[0].laser_armed is True
    assert buf.take(T0 + 10 * MS)[0].laser_armed is None
    assert buf.take(T0 + 51 * MS)[0].laser_armed is False   # no controller command for 51 ms


def test_a_stale_or_future_arm_request_renews_nothing():
    """A request queued behind a dead link answers a tick long gone: it must not re-arm when it arrives."""
    s = armed_safety()
    s.on_arm(arm(stamp=T0 + 20 * MS), T0 + 20 * MS + ARM_MAX_AGE_NS + 1)       # delivered 100 ms late
    assert s.stale_arms == 1
    assert not s.update(T0 + 20 * MS + ARM_MAX_AGE_NS + 1)                    # the old lease ran out
    s2 = armed_safety()
    s2.on_arm(arm(stamp=T0 + 10**9), T0 + 30 * MS)                            # a tick not reached yet
    assert s2.stale_arms == 1 and not s2.update(T0 + 51 * MS)
    s2.on_arm(arm(stamp=T0 + 52 * MS), T0 + 60 * MS)                          # a fresh one re-arms
    assert s2.armed
    s2.on_arm(arm(False, stamp=0), T0 + 70 * MS)                              # a release always counts
    assert not s2.armed
