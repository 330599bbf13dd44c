"""The device node's core: the tick's command buffer, and the laser's safety (safety.py) applied to it.

Fires are checked by `Safety` when they arrive (device clock at receipt) and queued for the next tick;
a disarm before that tick drops them (refused, with the reason).
"""
from __future__ import annotations

from protocol import messages as m
from services.device.driver import Commands
from services.device.safety import Safety


class CommandBuffer:
    """Commands received since the last tick; the latest goal/enable wins, fires queue in order."""

    def __init__(self) -> None:
        self.received: dict[int, int] = {}    # stamp -> commands received stamped with it (lockstep)
        self.pending = Commands()
        self.safety = Safety()
        self.driver_armed = False             # what the driver was last told
        self.refused: list[m.LaserEvent] = []

    @property
    def laser_armed(self) -> bool:
        return self.safety.armed

    def goal(self, msg: m.Goal) -> None:
        if not msg.hold:
            self.pending.goal = msg

    def count(self, stamp_ns: int) -> None:
        self.received[stamp_ns] = self.received.get(stamp_ns, 0) + 1
        if len(self.received) > 64:   # only the current tick's matter
            for k in sorted(self.received)[:-32]:
                del self.received[k]

    def enable(self, msg: m.DeviceEnable) -> None:
        self.count(msg.stamp_ns)
        self.pending.enable = msg

    def arm(self, msg: m.ArmRequest, now_ns: int) -> None:
        self.count(msg.stamp_ns)
        self.safety.on_arm(msg, now_ns)
        self.apply(now_ns)

    def permit(self, msg: m.SessionPermit, now_ns: int) -> None:
        # the session's channel: not one of the controller's counted tick commands
        self.safety.on_permit(msg, now_ns)
        self.apply(now_ns)

    def operator(self, msg: m.OperatorTargets) -> None:
        self.count(msg.stamp_ns)
        self.pending.operator = msg

    def fire(self, msg: m.LaserFire, now_ns: int) -> None:
        self.count(msg.stamp_ns)
        check = self.safety.check(msg, now_ns)
        if check.refusals:
            self.refused.append(m.LaserEvent(stamp_ns=now_ns, shot_id=msg.shot_id, target_id=msg.target_id,
                                             fired=False, burn_id=-1, pulse_ns=0, refusals=check.refusals,
                                             check_error_um=check.error_um))
        else:
            self.pending.fire.append((msg, check.error_um))

    def apply(self, now_ns: int) -> None:
        """Lapse the leases at now_ns and tell the driver when the arming changed; a disarm drops the
        fires queued before it."""
        armed = self.safety.update(now_ns)
        if armed != self.driver_armed:
            self.pending.laser_armed = armed
            self.driver_armed = armed
        if not armed and self.pending.fire:
            for msg, err in self.pending.fire:
                reasons = self.safety.arming_refusals() or ["laser_not_armed"]
                for r in reasons:
                    self.safety.refusals[r] += 1
                self.refused.append(m.LaserEvent(stamp_ns=now_ns, shot_id=msg.shot_id, target_id=msg.target_id,
                                                 fired=False, burn_id=-1, pulse_ns=0, refusals=reasons,
                                                 check_error_um=err))
            self.pending.fire.clear()

    def take(self, now_ns: int) -> tuple[Commands, list[m.LaserEvent]]:
        self.apply(now_ns)
        cmds, refused = self.pending, self.refused
        self.pending, self.refused = Commands(), []
        return cmds, refused
