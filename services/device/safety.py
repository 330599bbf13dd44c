"""The device's own laser safety: the arming leases and the re-check of every shot, in device time.

Nothing upstream is trusted. The laser is armed only while both channels are current:
- the controller's arm request (`ArmRequest`), a lease of ARM_LEASE_NS renewed by the controller;
- the session's permit (`SessionPermit`), a lease of PERMIT_LEASE_NS renewed by the orchestrator, which
  also carries the operator's enable (a held switch: it lapses with the permit). A permit starts denied;
  a grant that lapsed or was withdrawn is dead for good (its renewals are refused), so only a new grant
  re-arms: a link that drops and comes back does not revive it.
Every lease is measured from the device clock at receipt, never from a stamp a sender wrote. An arm
request also names the device pose tick it answers: one answering a tick older than ARM_MAX_AGE_NS (a
request queued behind a dead link, delivered when the link returns) or a tick the device has not reached
renews nothing. The echoed stamp can only shorten a lease, never lengthen it.

A shot (`LaserFire`) is refused unless the laser is armed, its stamp is within FIRE_MAX_AGE_NS of the
device clock (and not ahead of it), its shot id is above every one seen in this run, its target is in
the session's plan and not burnt, and the beam, computed here from the device's own latest ASAP pose with
the session's calibration and plane, lies within the plan's tolerance of that target and outside every
avoidance zone. With tracking the plan moves with the tracker's latest healthy eye transform (the one
input from another service the check uses: without a fresh one it refuses).

Pure: numpy only; the device node feeds it and applies what it says.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m

ARM_LEASE_NS = 50_000_000          # the controller's commands at most 50 ms apart
PERMIT_LEASE_NS = 500_000_000      # the session's permit renewed within 500 ms
ARM_MAX_AGE_NS = 100_000_000       # an arm request answering an older pose tick is stale (a queued one)
FIRE_MAX_AGE_NS = 30_000_000       # a shot decided on a pose older than this is stale (beam moved)
TRACKER_MAX_AGE_NS = 100_000_000   # three frames at 30 Hz


@dataclass(frozen=True)
class Check:
    refusals: list[str]
    error_um: float          # in-plane distance, device's beam to the target; -1 when not computed


class Safety:
    def __init__(self) -> None:
        self.grant_id: int | None = None
        self.permit_ns: int | None = None
        self.operator_enable = False
        self.dead_grants: set[int] = set()
        self.arm_ns: int | None = None
        self.plan: m.DevicePlan | None = None
        self.pose: tuple[np.ndarray, np.ndarray] | None = None    # (p_mm, R) of the latest own pose
        self.eye: tuple[int, np.ndarray, bool] | None = None       # (stamp, T, healthy) latest tracker pose
        self.last_shot = -1
        self.burnt: set[int] = set()
        self.refusals: Counter = Counter()
        self.shots_fired = 0
        self.armed = False
        self.reason = "no permit yet"
        self.revivals_refused = 0
        self.stale_arms = 0

    # ------------------------------------------------------------ inputs
    def on_permit(self, msg: m.SessionPermit, now_ns: int) -> None:
        if not msg.permitted:
            if self.grant_id is not None:
                self.dead_grants.add(self.grant_id)
            self.dead_grants.add(msg.grant_id)
            self.grant_id, self.permit_ns = None, None
            self.reason = f"permit withdrawn: {msg.reason}" if msg.reason else "permit withdrawn"
            self.operator_enable = False
            self.update(now_ns)
            return
        if msg.grant_id in self.dead_grants:
            self.revivals_refused += 1
            return
        if self.grant_id is not None and msg.grant_id != self.grant_id:
            self.dead_grants.add(self.grant_id)   # one grant at a time: a new one replaces the old
        self.grant_id, self.permit_ns, self.operator_enable = msg.grant_id, now_ns, msg.operator_enable
        self.update(now_ns)

    def on_arm(self, msg: m.ArmRequest, now_ns: int) -> None:
        if not msg.armed:
            self.arm_ns = None
            self.reason = "arm request released"
        elif msg.stamp_ns > now_ns or now_ns - msg.stamp_ns > ARM_MAX_AGE_NS:
            self.stale_arms += 1          # renews nothing; the lease it would have renewed runs out
        else:
            self.arm_ns = now_ns
        self.update(now_ns)

    def on_plan(self, msg: m.DevicePlan) -> None:
        self.plan = msg
        self.burnt = set()

    def on_pose(self, pose: m.AsapPose) -> None:
        self.pose = (np.asarray(pose.platform_p_mm, float),
                     Rotation.from_quat(pose.platform_q_xyzw).as_matrix())

    def on_tracker(self, msg: m.TrackerPose) -> None:
        if self.eye is None or msg.stamp_ns >= self.eye[0]:
            self.eye = (msg.stamp_ns, np.asarray(msg.T_3d, float), bool(msg.healthy and not msg.lost))

    def fired(self, target_id: int) -> None:
        self.burnt.add(int(target_id))

    # ------------------------------------------------------------ leases
    def update(self, now_ns: int) -> bool:
        """Lapse what was not renewed; True while armed."""
        lapse = ""
        if self.permit_ns is not None and now_ns - self.permit_ns > PERMIT_LEASE_NS:
            self.dead_grants.add(self.grant_id)
            self.grant_id, self.permit_ns, self.operator_enable = None, None, False
            lapse = f"permit lapsed (not renewed for {PERMIT_LEASE_NS // 1_000_000} ms)"
        if self.arm_ns is not None and now_ns - self.arm_ns > ARM_LEASE_NS:
            self.arm_ns = None
            lapse = f"arm request lapsed (no controller command for {ARM_LEASE_NS // 1_000_000} ms)"
        armed = self.permitted and self.arm_requested and self.operator_enable
        if armed:
            self.reason = ""
        elif lapse:
            self.reason = lapse
        elif not self.reason:
            self.reason = self._why_not()
        self.armed = armed
        return armed

    @property
    def permitted(self) -> bool:
        return self.permit_ns is not None

    @property
    def arm_requested(self) -> bool:
        return self.arm_ns is not None

    def _why_not(self) -> str:
        if not self.permitted:
            return "no permit"
        if not self.arm_requested:
            return "no arm request"
        return "operator enable released"

    def arming_refusals(self) -> list[str]:
        out = []
        if not self.permitted:
            out.append("permit_denied")
        if not self.arm_requested:
            out.append("arm_not_requested")
        if not self.operator_enable:
            out.append("operator_enable_released")
        return out

    # ------------------------------------------------------------ the shot
    def check(self, fire: m.LaserFire, now_ns: int) -> Check:
        """Refusals for this shot at device time now_ns (empty: it may go to the laser). A refused shot
        id is used up as well: a shot is judged once."""
        self.update(now_ns)
        out = self.arming_refusals()
        if fire.stamp_ns > now_ns:
            out.append("shot_from_future")
        elif now_ns - fire.stamp_ns > FIRE_MAX_AGE_NS:
            out.append("stale_shot")
        if fire.shot_id <= self.last_shot:
            out.append("duplicate_shot")
        else:
            self.last_shot = fire.shot_id
        err_um = -1.0
        plan = self.plan
        if plan is None:
            out.append("no_plan")
        else:
            ids = plan.target_ids.tolist()
            if fire.target_id not in ids:
                out.append("target_not_in_plan")
            elif fire.target_id in self.burnt:
                out.append("target_already_burnt")
            index = ids.index(fire.target_id) if fire.target_id in ids else None
            geo = self._geometry(plan, now_ns, index)
            if isinstance(geo, str):
                out.append(geo)
            else:
                err_um, in_zone = geo
                if index is not None and (err_um < 0 or err_um > plan.tolerance_um):
                    out.append("beam_off_target")
                if in_zone:
                    out.append("in_avoidance_zone")
        for r in out:
            self.refusals[r] += 1
        return Check(out, err_um)

    def _geometry(self, plan: m.DevicePlan, now_ns: int, index: int | None):
        """(error_um to the target or -1, in a zone) from the device's own pose, or a refusal reason."""
        if self.pose is None:
            return "no_pose"
        n, q = plan.plane_normal, plan.plane_point_mm
        targets = plan.targets_mm
        zones = [(z.center_mm, z.radius_mm) for z in plan.zones]
        if plan.tracking:
            if self.eye is None or not self.eye[2] or now_ns - self.eye[0] > TRACKER_MAX_AGE_NS:
                return "tracker_unhealthy"
            T = self.eye[1]
            Rt, tt = T[:3, :3], T[:3, 3]
            n, q = Rt @ n, Rt @ q + tt
            targets = targets @ Rt.T + tt
            zones = [(Rt @ c + tt, r) for c, r in zones]
        beam = beam_on_plane(self.pose[0], self.pose[1], plan.tip_offset_mm, n, q)
        if beam is None:
            return -1.0, False
        in_zone = any(_in_plane_norm(beam - c, n) <= r for c, r in zones)
        err = -1.0 if index is None else _in_plane_norm(beam - targets[index], n) * 1e3
        return err, in_zone


def beam_on_plane(p_mm, R, offset_mm, normal, point_mm) -> np.ndarray | None:
    """Where the probe's ray (from the tip p + R @ offset, along R @ offset) meets the plane; None when
    it runs parallel to it or the plane lies behind the tip."""
    d = R @ np.asarray(offset_mm, float)
    tip = np.asarray(p_mm, float) + d
    axis = d / np.linalg.norm(d)
    den = float(normal @ axis)
    if abs(den) < 1e-6:
        return None
    s = float(normal @ (point_mm - tip)) / den
    return None if s < 0 else tip + s * axis


def _in_plane_norm(v: np.ndarray, normal: np.ndarray) -> float:
    return float(np.linalg.norm(v - float(v @ normal) * normal))
