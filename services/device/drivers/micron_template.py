"""A driver for the real Micron: copy this file, fill in `MicronHardware`, and select it with
`MICRON_DRIVER=yourpackage.module:YourDriver` (or add it to services.device.driver.DRIVERS).

Everything that talks to hardware sits behind `MicronHardware`; until those calls are written each
raises NotConnected, and the driver reports the DISCONNECTED state and refuses commands cleanly.
"""
from __future__ import annotations

import time
from typing import Any

from protocol import messages as m
from services.device.driver import Commands, Driver, NotConnected, Readings, Result


class MicronHardware:
    """The real calls. Replace each body with the vendor's API (ASAP, Micron controller, cameras, laser)."""

    def connect(self, config: dict[str, Any]) -> None:
        raise NotConnected("not connected: MicronHardware.connect is not written yet")

    def disconnect(self) -> None:
        pass

    def read_asap(self) -> list[m.AsapPose]:
        """Every ASAP sample since the last call (1 kHz), stamped by the device clock."""
        raise NotConnected("not connected: MicronHardware.read_asap is not written yet")

    def read_cameras(self) -> list[tuple[m.CameraFrame, m.CameraFrame]]:
        """Every hardware-triggered frame pair since the last call."""
        raise NotConnected("not connected: MicronHardware.read_cameras is not written yet")

    def read_laser_events(self) -> list[m.LaserEvent]:
        raise NotConnected("not connected: MicronHardware.read_laser_events is not written yet")

    def send_goal(self, tip_mm, rcm_mm, offset_mm) -> None:
        raise NotConnected("not connected: MicronHardware.send_goal is not written yet")

    def set_enabled(self, enabled: bool) -> None:
        raise NotConnected("not connected: MicronHardware.set_enabled is not written yet")

    def set_laser_armed(self, armed: bool) -> None:
        """The laser's hardware enable: wire it so that it also drops on its own when the host goes
        quiet (the device node disarms within its leases, the hardware should not need it)."""
        raise NotConnected("not connected: MicronHardware.set_laser_armed is not written yet")

    def fire(self, target_id: int) -> None:
        raise NotConnected("not connected: MicronHardware.fire is not written yet")

    def clock_ns(self) -> int:
        raise NotConnected("not connected: MicronHardware.clock_ns is not written yet")


class MicronDriver(Driver):
    name = "micron"
    steppable = False  # the hardware has its own clock: the node polls it

    def __init__(self, hardware: MicronHardware | None = None) -> None:
        super().__init__()
        self.hw = hardware or MicronHardware()

    def on_configure(self, config: dict[str, Any]) -> Result:
        try:
            self.hw.connect(config)
        except NotConnected as exc:
            self.detail = str(exc)
            self.state = self.state.__class__.DISCONNECTED
            return Result.ERROR
        return Result.OK

    def on_finalize(self) -> None:
        self.hw.disconnect()

    @property
    def stamp_ns(self) -> int:
        try:
            return self.hw.clock_ns()
        except NotConnected:
            return time.monotonic_ns()  # only for status while disconnected

    def read(self, period_ns: int) -> Readings:
        self.require_active()
        return Readings(poses=self.hw.read_asap(), frames=self.hw.read_cameras(),
                        laser_events=self.hw.read_laser_events())

    def write(self, commands: Commands) -> Result:
        self.require_active()
        if commands.laser_armed is not None:
            self.hw.set_laser_armed(commands.laser_armed)
            self.laser_armed = commands.laser_armed
        if commands.enable is not None:
            self.hw.set_enabled(commands.enable.enabled)
            self.enabled = commands.enable.enabled
        if commands.goal is not None and not commands.goal.hold:
            self.hw.send_goal(commands.goal.tip_mm, commands.goal.rcm_mm, commands.goal.offset_mm)
        for fire, _ in commands.fire:
            self.hw.fire(fire.target_id)
        return Result.OK
