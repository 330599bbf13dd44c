"""The device node: serves any driver on the device keys.

realtime     ticks paced to the wall clock (1 kHz poses, 30 Hz frames)
accelerated  ticks as fast as the pipeline answers: while a controller holds the `lockstep/controller`
             liveliness token, poses are published with `lockstep=true`, and every Nth one (`answer=true`,
             N = MICRON_LOCKSTEP_TICKS, default 1) waits for the controller's Goal answering its stamp;
             the controller emits commands only on those ticks, so one seed gives one result
external     the driver has its own clock (real hardware): the node polls it

The laser's safety is the device's own (safety.py): both arming channels are leases in device time,
checked every tick, and every shot is re-checked on arrival; an arming change is published at once.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import time
from collections import deque

import zenoh

from protocol import keys as K
from protocol import messages as m
from services.device.core import CommandBuffer
from services.device.driver import Driver, Result, State, make_driver
from services.node import Node, serve

log = logging.getLogger("micron.device")

TICK_NS = 1_000_000
STATUS_EVERY_TICKS = 100
STATUS_WAITING_S = 0.5    # wall seconds between statuses while a lockstep answer is awaited
LOCKSTEP_WARN_S = 30.0


class DeviceNode:
    def __init__(self, node: Node, driver: Driver, clock: str, scenario: str, seed: int, answer_every: int = 1,
                 controller=None):
        self.node, self.driver, self.clock = node, driver, clock
        self.controller = controller      # a ControllerNode hosted in this process (MICRON_CONTROLLER_IN_DEVICE)
        self.answer_every = max(1, int(answer_every))
        self.cmds = CommandBuffer()
        self.participants: set[str] = set()
        self.answered_ns = -1
        self.ticks = 0
        self.lockstep_timeouts = 0
        self.lockstep_waits = 0           # round trips waited for, and the wall time they took
        self.lockstep_wait_ns = 0
        self.reset_pending = False
        self.answer_commands = 0
        self.published_armed = False
        self.config = {"scenario": scenario, "seed": seed}
        # through self.cmds at call time: a reset replaces the buffer (and with it every grant and lease)
        from_controller = {"device/cmd/goal": self.on_goal,
                           "device/cmd/enable": lambda msg: self.cmds.enable(msg),
                           "device/cmd/operator": lambda msg: self.cmds.operator(msg),
                           "device/cmd/laser": self.on_fire,
                           "device/cmd/arm": lambda msg: self.cmds.arm(msg, self.driver.stamp_ns)}
        self.to_controller: deque = deque()   # hosted: (key, message) the controller is given after the tick
        if controller is None:
            for rel, handler in from_controller.items():
                node.subscribe(rel, handler)
        else:
            # The controller's commands come from its publish calls, its inputs from this node's, each
            # also on the keys: no other process can command this device, and no wire in the tick's loop.
            controller.node.loopback.update(from_controller)
            self.node.loopback.update({rel: (lambda msg, r=rel: self.to_controller.append((r, msg)))
                                       for rel in ("device/asap/pose", "device/laser/event")})
            controller.on_wait = self.while_controller_waits
            self._controller_handlers = {"device/asap/pose": controller.on_pose,
                                         "device/laser/event": controller.on_laser}
            self._status_at = time.monotonic()
        node.subscribe("device/cmd/permit", lambda msg: self.cmds.permit(msg, self.driver.stamp_ns))
        node.subscribe("device/cmd/plan", self.on_plan)
        node.subscribe("tracker/pose", lambda msg: self.cmds.safety.on_tracker(msg))
        node.subscribe("sim/cmd/reset", self.on_reset)
        node.subscribe("sim/cmd/postop", self.on_postop)
        # set before the watch: its history (tokens already there) may arrive on a zenoh thread at once
        self._ns_len = len(node.key("lockstep/"))
        node.watch_liveliness("lockstep/*", self._on_token)
        # the session's channel dies with the orchestrator: withdraw the permit at once rather than let
        # its 500 ms lease run on with nobody supervising (a burn could land in that window)
        node.watch_liveliness("alive/orchestrator", self._on_orchestrator_token, history=False)

    # ------------------------------------------------------------ inputs
    def _on_token(self, sample: zenoh.Sample) -> None:
        # liveliness arrives on a zenoh thread: a set update is atomic enough, and only read by the loop
        name = str(sample.key_expr)[self._ns_len:]
        if sample.kind == zenoh.SampleKind.PUT:
            self.participants.add(name)
        else:
            self.participants.discard(name)

    def _on_orchestrator_token(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        withdraw = m.SessionPermit(stamp_ns=self.driver.stamp_ns, grant_id=-1, permitted=False, operator_enable=False,
                                   reason="the orchestrator's liveliness was lost")
        # through the loop's inbox like every command (this callback runs on zenoh's thread)
        self.node.inbox.put((self.node.key("device/cmd/permit"), withdraw,
                             lambda msg: self.cmds.permit(msg, self.driver.stamp_ns)))

    def on_goal(self, msg: m.Goal) -> None:
        self.cmds.goal(msg)
        self.answered_ns = max(self.answered_ns, msg.stamp_ns)
        self.answer_commands = msg.commands

    def on_fire(self, msg: m.LaserFire) -> None:
        self.cmds.fire(msg, self.driver.stamp_ns)
        self.arming_changed()

    def on_plan(self, msg: m.DevicePlan) -> None:
        self.cmds.safety.on_plan(msg)
        log.info("device: plan %d, %d targets, tolerance %.0f um%s", msg.plan_id, len(msg.target_ids),
                 msg.tolerance_um, ", tracking" if msg.tracking else "")

    def arming_changed(self) -> None:
        """Publish the status at once when the arming changed (monitors and tests time the disarm)."""
        armed = self.cmds.safety.armed
        if armed != self.published_armed:
            self.published_armed = armed
            sf = self.cmds.safety
            log.info("device: laser %s at %d ns%s", "armed" if armed else "disarmed", self.driver.stamp_ns,
                     "" if armed else f" ({sf.reason})")
            self.publish_status()

    def on_reset(self, msg: m.SimReset) -> None:
        if msg.clock != self.clock and self.clock != "external":
            self.clock = msg.clock
        if self.driver.reset(msg.scenario, msg.seed, msg.fidelity) is Result.OK:
            self.driver.reset_id = msg.request_id
            self.cmds = CommandBuffer()
            self.answered_ns = -1
            self.reset_pending = True   # a lockstep wait for the old world's tick ends here
            log.info("device: reset to %s seed %d, %s rig (%s clock)", msg.scenario, msg.seed, msg.fidelity, self.clock)
        else:
            log.warning("device: reset refused: %s", self.driver.detail)
        self.publish_status()

    def on_postop(self, msg: m.SimPostopRequest) -> None:
        if hasattr(self.driver, "postop"):
            self.node.publish(f"{K.TRUTH_PREFIX}/postop", self.driver.postop(msg.request_id))

    # ------------------------------------------------------------ one tick
    def tick(self) -> int | None:
        """write, read, publish; returns the stamp of the pose published (for lockstep), if any."""
        commands, refused = self.cmds.take(self.driver.stamp_ns)
        self.arming_changed()
        if self.driver.state is State.ACTIVE:
            self.driver.write(commands)
        readings = self.driver.read(TICK_NS) if self.driver.state is State.ACTIVE else None
        for ev in refused:
            self.node.publish("device/laser/event", ev)
        if readings is None:
            return None
        if readings.poses:
            self.cmds.safety.on_pose(readings.poses[-1])
        lockstep = self.clock == "accelerated" and "controller" in self.participants
        last = None
        for pose in readings.poses:
            pose.lockstep = lockstep
            pose.answer = (not lockstep) or pose.seq % self.answer_every == 0
            self.node.publish("device/asap/pose", pose)
            last = pose.stamp_ns if lockstep and pose.answer else last
        for left, right in readings.frames:
            self.node.publish("device/camera/left", left)
            self.node.publish("device/camera/right", right)
        for ev in readings.laser_events:
            if ev.fired:
                self.cmds.safety.fired(ev.target_id)
                self.cmds.safety.shots_fired += 1
                # the device's own record of every emission: it survives a link that is down
                log.info("device: burn %d (shot %d, target %d) at %d ns", ev.burn_id, ev.shot_id, ev.target_id,
                         ev.stamp_ns)
            else:
                for r in ev.refusals:
                    self.cmds.safety.refusals[r] += 1
            self.node.publish("device/laser/event", ev)
        for rel, msg in readings.truth:
            self.node.publish(f"{K.TRUTH_PREFIX}/{rel}", msg)
        self.ticks += 1
        if self.ticks % STATUS_EVERY_TICKS == 0:
            self.publish_status()
        return last

    def publish_status(self) -> None:
        sf = self.cmds.safety
        self.node.stats.update(ticks=self.ticks, lockstep_timeouts=self.lockstep_timeouts,
                               lockstep_waits=self.lockstep_waits, lockstep_wait_s=self.lockstep_wait_ns / 1e9,
                               participants=sorted(self.participants), permit_revivals_refused=sf.revivals_refused,
                               stale_arm_requests=sf.stale_arms)
        st = dataclasses.replace(
            self.driver.status(self.clock), laser_armed=bool(self.driver.laser_armed and sf.armed),
            permitted=sf.permitted, arm_requested=sf.arm_requested, operator_enable=sf.operator_enable,
            disarm_reason="" if sf.armed else sf.reason, plan_id=sf.plan.plan_id if sf.plan else -1,
            shots_fired=sf.shots_fired, refusals=dict(sf.refusals))
        self.node.publish("device/status", st)

    def drain(self, timeout_s: float = 0.0) -> bool:
        """Dispatch queued messages; False once the node is stopping."""
        item = self.node.next_event(timeout_s)
        while item is not None:
            self.node.dispatch(item)
            item = self.node.next_event(0)
        return not self.node.stop_event.is_set()

    # ------------------------------------------------------------ loops
    def run(self) -> None:
        self.node.install_signal_handlers()
        self.node.start()
        self.publish_status()
        t0_wall = time.monotonic_ns()
        t0_dev = self.driver.stamp_ns
        while self.drain():
            if self.driver.state is not State.ACTIVE:
                self.drain(0.1)
                self.publish_status()
                continue
            if self.clock == "realtime":
                due = t0_dev + (time.monotonic_ns() - t0_wall)
                if self.driver.stamp_ns + TICK_NS > due:
                    time.sleep(min(0.0005, (self.driver.stamp_ns + TICK_NS - due) / 1e9))
                    continue
                self.tick()
                self.feed_controller()
            elif self.clock == "accelerated":
                stamp = self.tick()
                if self.controller is not None:
                    self.feed_controller(stamp)
                elif stamp is not None:
                    self.wait_answer(stamp)
                t0_wall, t0_dev = time.monotonic_ns(), self.driver.stamp_ns  # a switch to realtime starts here
            else:
                self.tick()
                self.feed_controller()
                time.sleep(0.0005)

    # ------------------------------------------------------------ a hosted controller
    def feed_controller(self, answer_stamp_ns: int | None = None) -> None:
        """Hand the hosted controller this tick's poses and laser events in the order they were published,
        each after what its inbox already holds, as its own process would take them. A lockstep tick's
        answer comes back through the loopback before this returns; its time counts as the round trip."""
        c = self.controller
        if c is None:
            return
        self.reset_pending = False
        t0_ns = time.monotonic_ns()
        handlers = self._controller_handlers
        while self.to_controller and not self.reset_pending and not self.node.stop_event.is_set():
            rel, msg = self.to_controller.popleft()
            item = c.node.next_event(0)
            while item is not None:
                c.node.dispatch(item)
                item = c.node.next_event(0)
            c.node.dispatch((self.node.key(rel), msg, handlers[rel]))
        self.to_controller.clear()    # after a reset: the old world's
        if answer_stamp_ns is not None:
            self.lockstep_waits += 1
            self.lockstep_wait_ns += time.monotonic_ns() - t0_ns

    def while_controller_waits(self) -> bool:
        """Called by the hosted controller while a lockstep tick waits (for a program, a vision result): this
        node's own messages are handled and its status goes out meanwhile. False ends the wait."""
        if not self.drain():
            return False
        if time.monotonic() - self._status_at > STATUS_WAITING_S:
            self._status_at = time.monotonic()
            self.publish_status()
        return not self.reset_pending

    def wait_answer(self, stamp_ns: int) -> None:
        """Wait while the controller lives: its liveliness token going away (a crash) ends the wait."""
        self.reset_pending = False
        t0_ns = time.monotonic_ns()
        try:
            self._wait_answer(stamp_ns)
        finally:
            self.lockstep_waits += 1
            self.lockstep_wait_ns += time.monotonic_ns() - t0_ns

    def _wait_answer(self, stamp_ns: int) -> None:
        t0 = last = status_at = time.monotonic()
        def answered() -> bool:
            return self.answered_ns >= stamp_ns and self.cmds.received.get(stamp_ns, 0) >= self.answer_commands

        while not answered() and "controller" in self.participants and not self.reset_pending:
            if not self.drain(0.05):
                return
            if time.monotonic() - status_at > STATUS_WAITING_S:
                # an idle lockstep rig waits here until a session's program comes: its status still goes
                # out, or an orchestrator started meanwhile never hears of the device
                status_at = time.monotonic()
                self.publish_status()
            if time.monotonic() - last > LOCKSTEP_WARN_S:
                last = time.monotonic()
                self.lockstep_timeouts += 1
                log.info("device: waiting %.0f s for the controller's answer to stamp %d", last - t0, stamp_ns)


def main(argv: list[str], hosted_controller=None) -> int:
    """hosted_controller: a callable that makes the ControllerNode this process hosts
    (MICRON_CONTROLLER_IN_DEVICE; orchestrator/cli/service.py composes the two)."""
    p = argparse.ArgumentParser(prog="micron service hardware_sim")
    p.add_argument("--driver", default=os.environ.get("MICRON_DRIVER", "sim"))
    p.add_argument("--clock", default=os.environ.get("MICRON_CLOCK", "realtime"),
                   choices=("realtime", "accelerated", "external"))
    p.add_argument("--scenario", default=os.environ.get("MICRON_SCENARIO", "clamped"))
    p.add_argument("--seed", type=int, default=int(os.environ.get("MICRON_SEED", "1")))
    args = p.parse_args(argv)
    node = Node("hardware_sim")
    driver = make_driver(args.driver)
    if driver.configure({"scenario": args.scenario, "seed": args.seed}) is Result.OK:
        driver.activate()
    else:
        log.warning("device: driver %s did not configure: %s", driver.name, driver.detail)
    clock = args.clock if driver.steppable else "external"
    controller = None
    if hosted_controller is not None and hosts_controller({**os.environ, "MICRON_DRIVER": args.driver}):
        # the controller in this process, as its own node (its identity, its keys, its liveliness): the
        # lockstep round trip without the router (docs/performance.md)
        controller = hosted_controller()
    device = DeviceNode(node, driver, clock, args.scenario, args.seed,
                        answer_every=int(os.environ.get("MICRON_LOCKSTEP_TICKS", "1")), controller=controller)
    try:
        if controller is not None:
            controller.node.start()
        return serve(node, lambda _: device.run())
    finally:
        if controller is not None:
            controller.node.close()
        driver.finalize()


def hosts_controller(env=os.environ) -> bool:
    """MICRON_CONTROLLER_IN_DEVICE=1 with the simulator's driver: the device's process runs the controller
    too, and the launcher starts no controller process. Any other driver keeps a controller of its own: a
    controller that hangs must not stop a real device's safety checks."""
    return env.get("MICRON_CONTROLLER_IN_DEVICE", "") == "1" and env.get("MICRON_DRIVER", "sim") == "sim"
