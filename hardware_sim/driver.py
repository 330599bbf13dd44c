"""The simulator as a device driver: the same contract a real Micron driver fills.

It turns the World's outputs into the device keys' messages (ASAP poses, camera frames, laser events)
and the truth messages, and applies the device commands (goal, enable, fire, operator targets).
"""
from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from hardware_sim.world import World
from protocol import messages as m
from services.device.driver import Commands, Driver, Readings, Result

IMAGE_W, IMAGE_H = 800, 600


class SimDriver(Driver):
    name = "sim"
    steppable = True

    def __init__(self) -> None:
        super().__init__()
        self.world: World | None = None

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, config: dict[str, Any]) -> Result:
        return self.reset(config.get("scenario", "clamped"), int(config.get("seed", 1)))

    def reset(self, scenario: str, seed: int, fidelity: str = "ideal") -> Result:
        try:
            self.world = World.from_scenario(scenario, seed=seed, fidelity=fidelity)
        except (FileNotFoundError, ValueError, KeyError) as exc:
            self.detail = f"cannot build scenario {scenario!r} ({fidelity} rig): {exc}"
            return Result.ERROR
        self.scenario, self.seed = scenario, seed
        self.seq = 0
        self.frame_seq = -1          # the latest frame actually rendered and sent
        self.frame_stamp_ns = 0
        self.late_frames: deque = deque()   # (hand-over stamp, frame pair, seq, trigger stamp, truth) not yet sent
        self.burn_targets: dict[int, int] = {}
        self.burns_sent = 0
        self.enabled = self.laser_armed = False
        self.world.set_enabled(False)
        self.world.set_laser_armed(False)
        self.detail = ""
        return Result.OK

    @property
    def stamp_ns(self) -> int:
        return self.world.stamp_ns if self.world is not None else 0

    # ------------------------------------------------------------ commands
    def write(self, commands: Commands) -> Result:
        self.require_active()
        w = self.world
        if commands.laser_armed is not None:
            # first: disarming wins over anything else this tick
            self.laser_armed = commands.laser_armed
            w.set_laser_armed(self.laser_armed)
        if commands.enable is not None:
            self.enabled = commands.enable.enabled
            w.set_enabled(self.enabled)
        if commands.goal is not None:
            g = commands.goal
            w.set_goal(g.tip_mm, g.rcm_mm, g.offset_mm)
        if commands.operator is not None and w.operator is not None:
            w.set_operator_targets(commands.operator.targets_mm)
        self._refused: list[m.LaserEvent] = []
        for fire, check_um in commands.fire:
            bid = w.request_fire()
            if bid is None:
                reason = "laser_not_armed" if not w.laser_armed else "pulse_in_progress"
                self._refused.append(m.LaserEvent(stamp_ns=w.stamp_ns, shot_id=fire.shot_id, target_id=fire.target_id,
                                                  fired=False, burn_id=-1, pulse_ns=0, refusals=[reason],
                                                  check_error_um=check_um))
            else:
                self.burn_targets[bid] = (fire.shot_id, fire.target_id, check_um)
        return Result.OK

    # ------------------------------------------------------------ one tick
    def read(self, period_ns: int) -> Readings:
        self.require_active()
        w = self.world
        out = w.step()
        self.saturated = out.saturated
        r = Readings()
        r.laser_events.extend(getattr(self, "_refused", []))
        self._refused = []
        if out.frame_due:
            left, right = w.render_pair()
            pair = tuple(m.CameraFrame(stamp_ns=out.stamp_ns, seq=out.frame_index, camera=cam, width_px=IMAGE_W,
                                       height_px=IMAGE_H, encoding="bgr8", data=img.tobytes())
                         for cam, img in (("left", left), ("right", right)))
            # a late frame (realism `frame_timing`) shows its trigger's scene and keeps its stamp, but is
            # handed over (and announced on the poses) only ticks later, as a slow camera link would
            self.late_frames.append((out.stamp_ns + w.frame_late_ticks * w.tick_ns, pair, out.frame_index,
                                     out.stamp_ns, self._truth_state()))
        delivered = []
        while self.late_frames and self.late_frames[0][0] <= out.stamp_ns:
            _, pair, self.frame_seq, self.frame_stamp_ns, truth = self.late_frames.popleft()
            delivered.append((pair, truth))
        a = out.asap
        r.poses.append(m.AsapPose(stamp_ns=out.stamp_ns, seq=self.seq, platform_p_mm=a.platform_p_mm,
                                  platform_q_xyzw=a.platform_q_xyzw, handle_p_mm=a.handle_p_mm,
                                  handle_q_xyzw=a.handle_q_xyzw, frame_seq=self.frame_seq,
                                  frame_stamp_ns=self.frame_stamp_ns, lockstep=False, answer=True,
                                  run_id=self.reset_id))
        self.seq += 1
        for pair, truth in delivered:
            r.frames.append(pair)
            r.truth.append(("state", truth))
        for ev in out.laser_events:
            shot, target, check_um = self.burn_targets.get(ev.burn_id, (-1, -1, -1.0))
            r.laser_events.append(m.LaserEvent(stamp_ns=ev.stamp_ns, shot_id=shot, target_id=target, fired=True,
                                               burn_id=ev.burn_id, pulse_ns=ev.pulse_ns, refusals=[],
                                               check_error_um=check_um))
        burns = w.laser.burns
        # a burn's truth goes out once it is complete: with `burn_smear`, at the end of its pulse
        while self.burns_sent < len(burns) and w.burn_final(self.burns_sent):
            b = burns[self.burns_sent]
            self.burns_sent += 1
            r.truth.append(("burn", m.SimBurn(stamp_ns=b.stamp_ns, burn_id=b.burn_id,
                                              target_id=self.burn_targets.get(b.burn_id, (-1, -1))[1],
                                              center_mm=b.center_mm, center_eye_mm=b.center_eye_mm,
                                              normal_eye=b.normal_eye)))
        return r

    def _truth_state(self) -> m.SimTruth:
        t = self.world.truth()
        z3 = np.zeros(3)
        return m.SimTruth(stamp_ns=t.stamp_ns, tip_mm=t.tip_mm,
                          beam_mm=t.beam_hit_mm if t.beam_hit_mm is not None else z3,
                          beam_uv_mm=t.beam_hit_uv_mm if t.beam_hit_uv_mm is not None else np.zeros(2),
                          tip_offset_mm=t.tip_offset_mm, eye_T=np.asarray(t.eye_T, float),
                          M_left=t.M_left, M_right=t.M_right)

    def postop(self, request_id: int) -> m.SimPostop:
        img, mp = self.world.postop_image()
        photo = self.world.postop_photo()
        burn_ids, burn_px = self.world.postop_burns_px()
        return m.SimPostop(request_id=request_id, width_px=int(img.shape[1]), height_px=int(img.shape[0]),
                           data=np.ascontiguousarray(img).tobytes(), origin_mm=np.asarray(mp.origin_uv_mm, float),
                           mm_per_px=float(mp.mm_per_px), photo_width_px=int(photo.shape[1]),
                           photo_height_px=int(photo.shape[0]), photo_data=np.ascontiguousarray(photo).tobytes(),
                           photo_burn_ids=burn_ids, photo_burn_px=burn_px)
