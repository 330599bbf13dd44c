"""The hardware boundary, in the manner of ros2_control's hardware interface.

A driver has lifecycle states and moves between them with `configure`, `activate`, `deactivate` and
`finalize`, each returning OK or ERROR. While ACTIVE, the device node calls `write(commands)` then
`read(period_ns)` once per device tick. A driver that loses its hardware reports DISCONNECTED: a state,
not an exception storm. The simulator, the replay driver and the real-Micron template derive from it
and are picked by name (`make_driver`).

| state        | allowed                                    |
|--------------|--------------------------------------------|
| unconfigured | configure                                  |
| inactive     | activate, finalize, configure again        |
| active       | read, write, deactivate                    |
| disconnected | finalize, configure (to retry)             |
| finalized    | nothing                                    |
"""
from __future__ import annotations

import enum
import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from protocol import messages as m


class State(str, enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"
    DISCONNECTED = "disconnected"
    ERROR = "error"


class Result(enum.Enum):
    OK = "ok"
    ERROR = "error"


class DriverError(RuntimeError):
    """A driver call made in a state that does not allow it, or that the hardware refused."""


class NotConnected(DriverError):
    """The hardware behind a driver is not reachable (or the calls to it are not written yet)."""


@dataclass
class Commands:
    """What the device node hands to `write` for one tick (the device command keys)."""
    goal: m.Goal | None = None
    enable: m.DeviceEnable | None = None                      # the servo
    laser_armed: bool | None = None                           # the device's arming decision, when it changed
    # (fire, the device's aim check in um) already checked by the device node's safety
    fire: list[tuple[m.LaserFire, float]] = field(default_factory=list)
    operator: m.OperatorTargets | None = None


@dataclass
class Readings:
    """What `read` returns for one tick (the device keys, plus truth for a simulator)."""
    poses: list[m.AsapPose] = field(default_factory=list)
    frames: list[tuple[m.CameraFrame, m.CameraFrame]] = field(default_factory=list)
    laser_events: list[m.LaserEvent] = field(default_factory=list)
    truth: list[tuple[str, m.Message]] = field(default_factory=list)   # (key below the truth prefix, message)


class Driver(ABC):
    """One device. Subclasses fill the `on_*` hooks and `read`/`write`; the base keeps the states."""

    name = "driver"
    # a driver whose clock the node advances (a simulator, a replay) versus one with its own clock
    steppable = False

    def __init__(self) -> None:
        self.state = State.UNCONFIGURED
        self.detail = ""
        self.enabled = False
        self.laser_armed = False
        self.saturated = False
        self.scenario = ""
        self.seed = 0
        self.reset_id = -1

    # ------------------------------------------------------------ lifecycle
    def configure(self, config: dict[str, Any]) -> Result:
        if self.state not in (State.UNCONFIGURED, State.INACTIVE, State.DISCONNECTED):
            return self._fail(f"configure not allowed while {self.state.value}")
        return self._to(self.on_configure(config), State.INACTIVE)

    def activate(self) -> Result:
        if self.state is not State.INACTIVE:
            return self._fail(f"activate not allowed while {self.state.value}")
        return self._to(self.on_activate(), State.ACTIVE)

    def deactivate(self) -> Result:
        if self.state is not State.ACTIVE:
            return self._fail(f"deactivate not allowed while {self.state.value}")
        self.laser_armed = False  # fail closed: no armed laser outside ACTIVE
        return self._to(self.on_deactivate(), State.INACTIVE)

    def finalize(self) -> Result:
        if self.state is State.ACTIVE:
            self.deactivate()
        self.on_finalize()
        self.state = State.FINALIZED
        return Result.OK

    def _to(self, result: Result, state: State) -> Result:
        if result is Result.OK:
            self.state = state
        elif self.state is not State.DISCONNECTED:
            self.state = State.ERROR if not self.detail.startswith("not connected") else State.DISCONNECTED
        return result

    def _fail(self, why: str) -> Result:
        self.detail = why
        return Result.ERROR

    def require_active(self) -> None:
        if self.state is not State.ACTIVE:
            raise DriverError(f"{self.name}: read/write needs the active state, not {self.state.value}")

    # ------------------------------------------------------------ hooks
    def on_configure(self, config: dict[str, Any]) -> Result:
        return Result.OK

    def on_activate(self) -> Result:
        return Result.OK

    def on_deactivate(self) -> Result:
        return Result.OK

    def on_finalize(self) -> None:
        pass

    @abstractmethod
    def read(self, period_ns: int) -> Readings:
        """Advance by one device tick (steppable drivers) or drain what arrived; return the readings."""

    @abstractmethod
    def write(self, commands: Commands) -> Result:
        """Apply the commands for the coming tick."""

    @property
    @abstractmethod
    def stamp_ns(self) -> int:
        """The device clock now."""

    def reset(self, scenario: str, seed: int, fidelity: str = "ideal") -> Result:
        """Rebuild the world (simulators only) on a fidelity profile (an opaque name to the device)."""
        return self._fail(f"{self.name}: reset is only for simulators")

    def status(self, clock: str) -> m.DeviceStatus:
        return m.DeviceStatus(stamp_ns=self.stamp_ns, driver=self.name, state=self.state.value,
                              enabled=self.enabled, laser_armed=self.laser_armed, saturated=self.saturated,
                              clock=clock, scenario=self.scenario, seed=self.seed, detail=self.detail,
                              reset_id=self.reset_id)


DRIVERS = {
    "sim": "hardware_sim.driver:SimDriver",
    "micron": "services.device.drivers.micron_template:MicronDriver",
    "replay": "services.device.drivers.replay:ReplayDriver",
}


def make_driver(name: str) -> Driver:
    """The driver named in config: `sim`, `replay`, `micron`, or `package.module:Class`."""
    target = DRIVERS.get(name, name)
    if ":" not in target:
        raise DriverError(f"unknown driver {name!r}; known: {', '.join(DRIVERS)} or module:Class")
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)()
