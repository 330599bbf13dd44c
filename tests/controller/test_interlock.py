"""Every interlock condition on its own refuses (and is counted); the device re-checks the same dict."""
import dataclasses

import pytest

from services.controller import interlock as il

NOW = 10_000_000_000


def good(**over) -> il.FireConditions:
    c = il.FireConditions(
        stamp_ns=NOW,
        vision_frame_stamp_ns=NOW - 40_000_000,
        beam_valid=True,
        beam_mm=(0.5, 0.0, 0.0),
        d_tip_mm=3.05,
        d_lim_mm=3.0,
        depth_tolerance_mm=0.3,
        tracking=True,
        tracker_healthy=True,
        target_id=7,
        plan_target_ids=(5, 6, 7, 8),
        burnt_target_ids=(5, 6),
        avoidance_zones=(((2.0, 0.0, 0.0), 0.5),),
        plane_normal=(0.0, 0.0, 1.0),
        phase="treat",
        operator_enable=True,
    )
    return dataclasses.replace(c, **over)


ONE_AT_A_TIME = {
    il.VISION_STALE: dict(vision_frame_stamp_ns=NOW - 66_900_000),
    il.BEAM_INVALID: dict(beam_valid=False),
    il.DEPTH_OUT_OF_RANGE: dict(d_tip_mm=3.31),
    il.TRACKER_UNHEALTHY: dict(tracker_healthy=False),
    il.TARGET_NOT_IN_PLAN: dict(target_id=9),
    il.TARGET_ALREADY_BURNT: dict(target_id=6),
    il.IN_AVOIDANCE_ZONE: dict(beam_mm=(1.6, 0.1, 0.0)),
    il.NOT_TREATING: dict(phase="reconstruct"),
    il.OPERATOR_ENABLE_RELEASED: dict(operator_enable=False),
}


def test_reason_names_are_the_protocol():
    assert il.REASONS == ("vision_stale", "beam_invalid", "depth_out_of_range", "tracker_unhealthy",
                          "target_not_in_plan", "target_already_burnt", "in_avoidance_zone", "not_treating",
                          "operator_enable_released")
    assert set(ONE_AT_A_TIME) == set(il.REASONS)


def test_all_good_passes():
    lock = il.Interlock()
    d = lock.check(good())
    assert d.ok and d.refusals == []
    assert sum(lock.counts.values()) == 0


@pytest.mark.parametrize("reason", il.REASONS)
def test_each_condition_alone_refuses_and_is_counted(reason):
    lock = il.Interlock()
    c = good(**ONE_AT_A_TIME[reason])
    d = lock.check(c)
    assert not d.ok and d.refusals == [reason]
    d = lock.check(c)
    assert lock.counts[reason] == 2
    assert all(v == 0 for k, v in lock.counts.items() if k != reason)
    assert il.evaluate(c) == [reason]


def test_boundaries():
    # exactly two frames of 33.4 ms is still fresh; a beam on the zone's rim is inside
    assert il.evaluate(good(vision_frame_stamp_ns=NOW - 66_800_000)) == []
    assert il.evaluate(good(beam_mm=(1.5, 0.0, 0.0))) == [il.IN_AVOIDANCE_ZONE]
    # a zone is a disk on the surface: height along the normal does not take the beam out of it
    assert il.evaluate(good(beam_mm=(2.0, 0.0, 5.0))) == [il.IN_AVOIDANCE_ZONE]
    assert il.evaluate(good(d_tip_mm=2.71)) == []
    assert il.evaluate(good(d_tip_mm=-3.0)) == [il.DEPTH_OUT_OF_RANGE]  # past the surface


def test_missing_data_fails_closed():
    assert il.VISION_STALE in il.evaluate(good(vision_frame_stamp_ns=None))
    assert il.BEAM_INVALID in il.evaluate(good(beam_mm=None))
    assert il.BEAM_INVALID in il.evaluate(good(beam_mm=(float("nan"), 0.0, 0.0)))
    assert il.DEPTH_OUT_OF_RANGE in il.evaluate(good(d_tip_mm=None))
    assert il.TARGET_NOT_IN_PLAN in il.evaluate(good(target_id=None))


def test_tracker_only_matters_when_tracking():
    assert il.evaluate(good(tracking=False, tracker_healthy=False)) == []


def test_several_reasons_at_once_each_counted():
    lock = il.Interlock()
    d = lock.check(good(phase="idle", operator_enable=False, beam_valid=False))
    assert d.refusals == [il.BEAM_INVALID, il.NOT_TREATING, il.OPERATOR_ENABLE_RELEASED]
    assert lock.counts[il.BEAM_INVALID] == lock.counts[il.NOT_TREATING] == lock.counts[il.OPERATOR_ENABLE_RELEASED] == 1
