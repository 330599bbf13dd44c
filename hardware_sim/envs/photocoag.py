"""`micron/Photocoag-v0`: retinal photocoagulation with a handheld micromanipulator, as a Gymnasium env.

An episode is a session's treatment phase. At reset the rig is calibrated, its surface reconstructed
and the pattern planned by the project's own pipeline (hardware_sim.envs.rig: the session's motion
programs, vision on rendered frames), so the policy starts from what the software knows, never from
the simulator's truth. The policy then commands the tip and the laser at the control rate.

Observation (a dict; "images", "frame_new" and "frame_time_s" only with images=True):
  asap          (ticks_per_step, 14) float64: each tick's ASAP sample, platform p_mm (3), q_xyzw (4),
                handle p_mm (3), q_xyzw (4), oldest first
  time_s        (1,) device time of the step's last tick, from the episode's start
  goal_mm       (3,) the tip goal commanded now (ASAP mm; the policy's own state, kept for it)
  target_uv_mm  (2,) the current target in the plan's surface frame (mm)
  target_index  index of the current target in the plan (len(plan) once all are burnt)
  laser_fired   1 if a pulse started during this step
  fire_refused  1 if this step's fire request was refused (see below)
  images        (2, 600, 800, 3) uint8: the left and right frames (bgr8) at the camera rate (30 Hz):
                the pair triggered during this step (frame_new = 1), zeros between frames (a read-only
                array that costs nothing; hold_frames=True repeats a copy of the latest pair instead,
                ~0.2 ms a step); a step of several ticks shows the last pair it triggered
  frame_new     1 if a frame was triggered during this step; frame_time_s (1,) the latest one's trigger time
The rig's calibration, plane and plan (RigKnowledge: estimates) are in reset's info["rig"].

Action: Box(-1, 1, (4,)). a[:3] * max_increment_mm moves the tip goal (ASAP mm), which is then kept
inside the manipulator's workspace (a cylinder 4 mm long and 4 mm across around the plan's neutral
tip, along the probe); the probe keeps pivoting about the plan's RCM. a[3] > 0 asks for a pulse at
the next tick for the current target.

Fail closed: a fire request is checked as the device checks a shot (services/device/safety.py), from
its own latest ASAP pose and the rig's calibration and plane: no current target, the beam predicted
from that geometry farther than fire_tolerance_um from the target (beam_off_target, on a still eye:
with tracking the device needs the tracker's pose, which the policy has; default the session's
tolerance: its 100 um threshold plus session.yaml's device_check margin) or in an avoidance zone, or
a pulse already in progress refuses it, and so does the tip out of the depth window
(|d_tip - d_lim| > tolerance, the controller's interlock). A refused fire does nothing; it is counted
in info["refused_fires"] and each of its reasons in info["refusals"].

Reward: -time_cost_per_s per device second; when a pulse lands, -error_cost_per_mm times the burn's
distance to its target (along the surface, against the simulator's truth, as the scoring service
measures it). A burn farther than off_plan_um from its target, or inside an avoidance zone, costs
off_plan_cost and ends the episode (terminated). Burning the whole plan ends it too (terminated);
time_limit_s of device time truncates it.

info: time_s, treat_time_s (start to the last pulse), burns_done, burn_errors_um (N,) in plan order
(-1 where unburnt), refusals (reasons counted), refused_fires, end ("", "done", "off_plan",
"avoidance_zone", "time_limit"), and the step's burn (target_index, error_um) when one landed.

Rig cache: rig_cache=DIR (or MICRON_RIG_CACHE) keeps each calibrated rig in DIR as a pickle, keyed
by its arguments and a hash of the simulator's, vision's and planner's sources and configs; the first
process to need a rig calibrates it (others wait on a lock) and every later one, e.g. each worker
of an AsyncVectorEnv, loads it in well under a second. The directory is trusted like code.

Seeds: with rig_seed=None (default) reset(seed=S) builds World(scenario, S), the rig of
`micron session --seed S`, and calibrates it (several CPU seconds, cached per process). With a
fixed rig_seed every episode uses that one calibrated rig, and the episode's seed draws a start
delay in [0, random_start_s) so the tremor, the eye and the noise differ from episode to episode.
"""
from __future__ import annotations

import copy
import math
import pickle
from collections import OrderedDict

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from hardware_sim.envs import rig as rig_mod

IMAGE_SHAPE = (2, 600, 800, 3)
SCENARIOS = ("clamped", "handheld", "phantom")
_CACHE: OrderedDict = OrderedDict()     # (scenario, seed, fidelity, calibration, pattern) -> PreparedRig
CACHE_SIZE = 6
DEFAULT_THRESHOLD_UM = 100.0            # `micron session --threshold-um`'s default


def prepared_rig(scenario: str, seed: int, fidelity, calibration, pattern_uv_mm, cache_dir=None) -> rig_mod.PreparedRig:
    """A calibrated rig, built once per process for each key (and once per cache_dir, when given);
    callers get a deep copy."""
    key = (scenario, int(seed), fidelity, repr(calibration), None if pattern_uv_mm is None
           else tuple(map(tuple, np.asarray(pattern_uv_mm, float))))
    if key not in _CACHE:
        def build():
            # through pickle once, as a rig loaded from the cache is: copies of a fresh World and of a
            # loaded one differ in the last bit (array layouts), and episodes must not depend on where
            # their rig came from
            r = rig_mod.prepare(scenario, int(seed), fidelity, calibration, pattern_uv_mm)
            return pickle.loads(pickle.dumps(r, protocol=pickle.HIGHEST_PROTOCOL))
        _CACHE[key] = build() if cache_dir is None else rig_mod.cached(cache_dir, key, build)
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    elif cache_dir is not None:
        rig_mod.cached(cache_dir, key, lambda: _CACHE[key])   # share a rig this process already has
    _CACHE.move_to_end(key)
    return copy.deepcopy(_CACHE[key])


def _asap_rows(samples) -> np.ndarray:
    # one concatenate for the whole step (the 1 kHz path: each numpy call costs about a microsecond)
    return np.concatenate([x for a in samples for x in (a.platform_p_mm, a.platform_q_xyzw, a.handle_p_mm,
                                                        a.handle_q_xyzw)]).reshape(len(samples), 14)


class PhotocoagEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scenario: str = "handheld", fidelity: str | None = None, images: bool = False,
                 ticks_per_step: int = 1, max_increment_mm: float = 0.5, time_limit_s: float = 60.0,
                 time_cost_per_s: float = 1.0, error_cost_per_mm: float = 10.0, off_plan_um: float = 250.0,
                 off_plan_cost: float = 100.0, calibration: str | dict = "session", rig_seed: int | None = None,
                 random_start_s: float | None = None, pattern_uv_mm=None, render_mode: str | None = None,
                 hold_frames: bool = False, rig_cache: str | None = None, fire_tolerance_um: float | None = None):
        if scenario not in SCENARIOS:
            raise ValueError(f"scenario {scenario!r}: one of {', '.join(SCENARIOS)}")
        if fidelity is not None and fidelity.split("-")[0] not in rig_mod.fidelities():
            raise ValueError(f"fidelity {fidelity!r}: one of {', '.join(rig_mod.fidelities())}")
        if int(ticks_per_step) < 1:
            raise ValueError(f"ticks_per_step must be >= 1, got {ticks_per_step}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
        cfg = rig_mod.session_config(calibration)   # a bad name fails here, not at the first reset
        if fire_tolerance_um is None:   # what `micron session` gives the device (its default threshold)
            fire_tolerance_um = DEFAULT_THRESHOLD_UM + float(cfg.get("device_check", {}).get("margin_um", 100.0))
        if not float(fire_tolerance_um) > 0:
            raise ValueError(f"fire_tolerance_um must be > 0, got {fire_tolerance_um}")
        self.fire_tolerance_um = float(fire_tolerance_um)
        self.scenario, self.fidelity, self.images = scenario, fidelity, bool(images)
        self.hold_frames = bool(hold_frames)
        self.rig_cache = rig_mod.cache_dir(rig_cache)
        self.k = int(ticks_per_step)
        self.max_increment_mm = float(max_increment_mm)
        self.time_limit_s, self.time_cost_per_s = float(time_limit_s), float(time_cost_per_s)
        self.error_cost_per_mm, self.off_plan_um, self.off_plan_cost = \
            float(error_cost_per_mm), float(off_plan_um), float(off_plan_cost)
        self.calibration, self.rig_seed = calibration, rig_seed
        self.random_start_s = (0.0 if rig_seed is None else 1.0) if random_start_s is None else float(random_start_s)
        self.pattern_uv_mm = None if pattern_uv_mm is None else np.asarray(pattern_uv_mm, float).reshape(-1, 2)
        self.render_mode = render_mode
        n = 32 if self.pattern_uv_mm is None else len(self.pattern_uv_mm)
        self.n_targets = n
        # positions within a metre of the tracker's origin; quaternions unit; time within the limit
        lim = np.tile(np.r_[np.full(3, 1e3), np.ones(4), np.full(3, 1e3), np.ones(4)], (self.k, 1))
        t_max = self.time_limit_s + self.k * 1e-3 + 1.0
        obs = {
            "asap": spaces.Box(-lim, lim, (self.k, 14), np.float64),
            "time_s": spaces.Box(0.0, t_max, (1,), np.float64),
            "goal_mm": spaces.Box(-1e3, 1e3, (3,), np.float64),
            "target_uv_mm": spaces.Box(-1e2, 1e2, (2,), np.float64),
            "target_index": spaces.Discrete(n + 1),
            "laser_fired": spaces.Discrete(2),
            "fire_refused": spaces.Discrete(2),
        }
        if self.images:
            obs.update(images=spaces.Box(0, 255, IMAGE_SHAPE, np.uint8), frame_new=spaces.Discrete(2),
                       frame_time_s=spaces.Box(0.0, t_max, (1,), np.float64))
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.world = None

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self.rig_seed is None:
            world_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2 ** 31 - 1))
        else:
            world_seed = int(self.rig_seed)
        r = prepared_rig(self.scenario, world_seed, self.fidelity, self.calibration, self.pattern_uv_mm, self.rig_cache)
        if len(r.knowledge.targets_uv_mm) != self.n_targets:
            raise ValueError(f"the plan has {len(r.knowledge.targets_uv_mm)} targets, the spaces {self.n_targets}")
        self.world_seed = world_seed
        self.world, self.rig, self._eye_T_plan = r.world, r.knowledge, r.plan_eye_T
        k = self.rig
        self._offset = k.tip_offset_mm
        self._goal = r.goal_tip_mm.copy()
        self._rcm = k.rcm_mm.copy()
        self._recent = list(r.recent_asap[-self.k:])
        # the workspace the device enforces, as the software knows it (around the plan's neutral tip)
        self._ws_centre, self._ws_axis = k.neutral_tip_mm, -k.tool_axis
        self._ws_half_len, self._ws_radius = 2.0, 2.0
        T_inv = np.linalg.inv(self._eye_T_plan)
        self._targets_eye = k.targets_mm @ T_inv[:3, :3].T + T_inv[:3, 3]
        self._zones_eye = k.zones_mm @ T_inv[:3, :3].T + T_inv[:3, 3]
        self._idx = 0
        self._errors = np.full(self.n_targets, -1.0)
        self._burns_done = 0
        self._burnt_ids: dict[int, int] = {}
        self._pending: dict[int, int] = {}      # burn id -> target index
        self.refusals: dict[str, int] = {}
        self.refused_fires = 0
        self._end = ""
        self._last_burn_ns: int | None = None
        self._frame = None
        self._frame_stamp_ns = 0
        w = self.world
        w.set_goal(self._goal, self._rcm, self._offset)
        w.set_enabled(True)
        w.set_laser_armed(True)          # treating: the session permits and the controller asks
        delay = int(self.np_random.uniform(0.0, self.random_start_s) / w.dt_s) if self.random_start_s > 0 else 0
        for _ in range(delay):
            self._recent.append(w.step().asap)
        self._recent = self._recent[-self.k:]
        self._t0_ns = w.stamp_ns
        if self.images:
            self._frame = np.stack(w.render_pair())   # the scene now: the first image the policy sees
            self._frame_stamp_ns = w.frame_stamp_ns
        info = self._info()
        info["rig"] = k.as_dict()
        info["rig"]["plan_stamp_s"] = (k.plan_stamp_ns - self._t0_ns) * 1e-9
        return self._obs(fired=False, frame_new=True), info

    # ------------------------------------------------------------------ step
    def step(self, action):
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        a0, a1, a2, a3 = (action if type(action) is np.ndarray and action.shape == (4,)
                          else np.asarray(action, dtype=np.float64).reshape(4)).tolist()
        if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3)):
            raise ValueError(f"action must be finite, got {action!r}")
        w = self.world
        if a0 != 0.0 or a1 != 0.0 or a2 != 0.0:
            m = self.max_increment_mm
            g = self._goal
            self._goal = self._in_workspace(np.array([g[0] + min(max(a0, -1.0), 1.0) * m,
                                                      g[1] + min(max(a1, -1.0), 1.0) * m,
                                                      g[2] + min(max(a2, -1.0), 1.0) * m]))
            w.set_goal(self._goal, self._rcm)    # the offset stays the calibrated one set at reset
        refused = a3 > 0.0 and not self._fire()
        reward, terminated, fired, frame_new, burn = 0.0, False, False, False, None
        rows = []
        for _ in range(self.k):
            out = w.step()
            rows.append(out.asap)
            if out.frame_due and self.images:
                self._frame = np.stack(w.render_pair())    # a new array: it goes to the policy uncopied
                self._frame_stamp_ns = out.stamp_ns
                frame_new = True
            for ev in out.laser_events:
                fired = True
                burn = self._land(ev)
                reward -= self.error_cost_per_mm * burn["error_um"] * 1e-3
                if burn["end"]:
                    reward -= self.off_plan_cost
                    terminated = True
            if terminated or self._idx >= self.n_targets:
                break
        reward -= self.time_cost_per_s * len(rows) * w.dt_s
        self._recent = rows if len(rows) == self.k else (self._recent + rows)[-self.k:]
        if self._idx >= self.n_targets and not self._end:
            self._end, terminated = "done", True
        t_s = (w.stamp_ns - self._t0_ns) * 1e-9
        truncated = not terminated and t_s >= self.time_limit_s - 1e-12
        if truncated:
            self._end = "time_limit"
        info = self._info(t_s)
        if burn is not None:
            info["burn"] = {"target_index": burn["target_index"], "error_um": burn["error_um"]}
        return self._obs(fired, frame_new, refused, t_s), float(reward), bool(terminated), bool(truncated), info

    def _in_workspace(self, goal: np.ndarray) -> np.ndarray:
        c, u = self._ws_centre, self._ws_axis
        d0, d1, d2 = goal[0] - c[0], goal[1] - c[1], goal[2] - c[2]
        ax = d0 * u[0] + d1 * u[1] + d2 * u[2]
        r0, r1, r2 = d0 - ax * u[0], d1 - ax * u[1], d2 - ax * u[2]
        r = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if abs(ax) <= self._ws_half_len and r <= self._ws_radius:
            return goal
        ax = min(max(ax, -self._ws_half_len), self._ws_half_len)
        f = self._ws_radius / r if r > self._ws_radius else 1.0
        return np.array([c[0] + ax * u[0] + f * r0, c[1] + ax * u[1] + f * r1, c[2] + ax * u[2] + f * r2])

    def _refuse(self, *reasons: str) -> bool:
        for r in reasons:
            self.refusals[r] = self.refusals.get(r, 0) + 1
        self.refused_fires += 1
        return False

    def _fire(self) -> bool:
        """The device's check of a fire request, from its own latest ASAP pose (fail closed); True
        when the pulse is on its way."""
        k = self.rig
        if self._idx >= self.n_targets:
            return self._refuse("target_not_in_plan")
        a = self._recent[-1]
        R = Rotation.from_quat(a.platform_q_xyzw).as_matrix()
        tip = a.platform_p_mm + R @ self._offset
        axis = R @ self._offset / np.linalg.norm(self._offset)
        n = k.plane_normal
        along = float(axis @ n)
        d_tip = float((k.plane_point_mm - tip) @ n) / along if abs(along) > 1e-6 else np.inf
        reasons = []
        if not np.isfinite(d_tip) or abs(d_tip - k.d_lim_mm) > k.depth_tolerance_mm:
            reasons.append("depth_out_of_range")
        if not (np.isfinite(d_tip) and d_tip >= 0):      # the device's beam meets no plane: fail closed
            reasons.append("beam_off_target")
        else:
            beam = tip + d_tip * axis

            def in_plane_mm(v):
                return float(np.linalg.norm(v - (v @ n) * n))

            # with a moving eye the device compares against the tracker's targets; the env has no
            # tracker of its own (the policy runs one), so it checks the aim on still eyes only
            if not k.tracking and in_plane_mm(beam - k.targets_mm[self._idx]) * 1e3 > self.fire_tolerance_um:
                reasons.append("beam_off_target")
            if any(in_plane_mm(beam - c) <= r for c, r in zip(k.zones_mm, k.zones_radius_mm)):
                reasons.append("in_avoidance_zone")
        if reasons:
            return self._refuse(*reasons)
        bid = self.world.request_fire()
        if bid is None:
            return self._refuse("pulse_in_progress")
        self._pending[bid] = self._idx
        return True

    def _land(self, ev) -> dict:
        """A pulse that started: its burn scored against the simulator's truth (reward only)."""
        idx = self._pending.pop(ev.burn_id)
        self._last_burn_ns = ev.stamp_ns
        truth = self.world.truth()
        b = next((b for b in truth.burns if b.burn_id == ev.burn_id), None)
        if b is None:   # the beam met no surface: nothing burnt, and nothing on the plan either
            self._end = "off_plan"
            return {"target_index": idx, "error_um": self.off_plan_um, "end": True}
        n = b.normal_eye / np.linalg.norm(b.normal_eye)

        def along_surface_um(p_eye):
            d = b.center_eye_mm - p_eye
            return float(np.linalg.norm(d - (d @ n) * n) * 1e3)

        err = along_surface_um(self._targets_eye[idx])
        self._errors[idx] = err
        self._burns_done += 1
        end = False
        if any(along_surface_um(c) <= r * 1e3 for c, r in zip(self._zones_eye, self.rig.zones_radius_mm)):
            self._end, end = "avoidance_zone", True
        elif err > self.off_plan_um:
            self._end, end = "off_plan", True
        self._idx = idx + 1
        return {"target_index": idx, "error_um": err, "end": end}

    # ------------------------------------------------------------------ views
    def _obs(self, fired: bool, frame_new: bool, refused: bool = False, t_s: float | None = None) -> dict:
        rows = self._recent
        if len(rows) < self.k:   # only at a reset with fewer samples than a step holds
            rows = [rows[0]] * (self.k - len(rows)) + rows
        idx = min(self._idx, self.n_targets - 1)
        obs = {
            "asap": _asap_rows(rows),
            "time_s": np.array([(self.world.stamp_ns - self._t0_ns) * 1e-9 if t_s is None else t_s]),
            "goal_mm": self._goal.copy(),
            "target_uv_mm": self.rig.targets_uv_mm[idx].copy(),
            "target_index": int(self._idx),
            "laser_fired": int(fired),
            "fire_refused": int(refused),
        }
        if self.images:
            if frame_new:
                obs["images"] = self._frame if not self.hold_frames else self._frame.copy()
            elif self.hold_frames:
                obs["images"] = self._frame.copy()
            else:   # between frames: zeros, read-only, on a buffer of its own (no step shares one)
                obs["images"] = np.broadcast_to(np.zeros(1, np.uint8), IMAGE_SHAPE)
            obs["frame_new"] = int(frame_new)
            obs["frame_time_s"] = np.array([max(self._frame_stamp_ns - self._t0_ns, 0) * 1e-9])
        return obs

    def _info(self, t_s: float | None = None) -> dict:
        if t_s is None:
            t_s = (self.world.stamp_ns - self._t0_ns) * 1e-9
        return {
            "time_s": t_s,
            "treat_time_s": 0.0 if self._last_burn_ns is None else (self._last_burn_ns - self._t0_ns) * 1e-9,
            "burns_done": self._burns_done,
            "burn_errors_um": self._errors.copy(),
            "refusals": dict(self.refusals),
            "refused_fires": self.refused_fires,
            "end": self._end,
        }

    def render(self):
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        left, right = self.world.render_pair() if self._frame is None else self._frame
        return np.ascontiguousarray(np.concatenate([left, right], axis=1)[..., ::-1])   # RGB, side by side

    def close(self):
        self.world = None
