"""The device node's core: the fire check every driver shares, and the tick's command buffer.

The device refuses a fire command that does not carry every interlock condition as true (fail
closed): a missing condition counts as false.
"""
from __future__ import annotations

import dataclasses

from protocol import messages as m
from services.device.driver import Commands

SESSION_SOURCE = "orchestrator"   # DeviceEnable.source prefix of the session's permission


def fire_refusals(fire: m.LaserFire, laser_armed: bool) -> list[str]:
    """Reasons to refuse this fire command; empty when it may go to the driver."""
    reasons = [reason for cond, reason in m.FIRE_CONDITIONS.items() if fire.conditions.get(cond) is not True]
    if not laser_armed:
        reasons.append("laser_not_armed")
    return reasons


class CommandBuffer:
    """Commands received since the last tick; the latest goal/enable wins, fires queue in order."""

    def __init__(self) -> None:
        self.received: dict[int, int] = {}    # stamp -> commands received stamped with it (lockstep)
        self.pending = Commands()
        self.enabled = False
        self.laser_armed = False          # effective: the session permits and the controller asks
        self.session_permits = True
        self.arm_requested = False
        self.refused: list[m.LaserEvent] = []

    def goal(self, msg: m.Goal) -> None:
        if not msg.hold:
            self.pending.goal = msg

    def count(self, stamp_ns: int) -> None:
        self.received[stamp_ns] = self.received.get(stamp_ns, 0) + 1
        if len(self.received) > 64:   # only the current tick's matter
            for k in sorted(self.received)[:-32]:
                del self.received[k]

    def enable(self, msg: m.DeviceEnable) -> None:
        if msg.source.startswith(SESSION_SOURCE):
            # the session's permission: not one of the controller's counted tick commands
            self.session_permits = msg.laser_armed
        else:
            self.count(msg.stamp_ns)
            self.arm_requested = msg.laser_armed
        # arming is the laser's own enable: the manual trials fire with the manipulator locked
        self.enabled, self.laser_armed = msg.enabled, self.session_permits and self.arm_requested
        self.pending.enable = dataclasses.replace(msg, laser_armed=self.laser_armed)
        if not self.laser_armed:
            # disarming wins over any fire queued before it
            self.pending.fire.clear()

    def operator(self, msg: m.OperatorTargets) -> None:
        self.count(msg.stamp_ns)
        self.pending.operator = msg

    def fire(self, msg: m.LaserFire, stamp_ns: int) -> None:
        self.count(msg.stamp_ns)
        reasons = fire_refusals(msg, self.laser_armed)
        if reasons:
            self.refused.append(m.LaserEvent(stamp_ns=stamp_ns, target_id=msg.target_id, fired=False,
                                             burn_id=-1, pulse_ns=0, refusals=reasons))
        else:
            self.pending.fire.append(msg)

    def take(self) -> tuple[Commands, list[m.LaserEvent]]:
        cmds, refused = self.pending, self.refused
        self.pending, self.refused = Commands(), []
        return cmds, refused
