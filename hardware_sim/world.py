"""The simulated world: hand, Micron, probe, eye, ASAP, cameras and laser on one 1 kHz clock.

    w = World.from_scenario("clamped", seed=1)
    w.set_goal(tip_mm, rcm_mm, offset_mm); w.set_enabled(True); w.set_laser_armed(True)
    out = w.step()                       # one tick; out.frame_due at camera triggers
    left, right = w.render_pair()        # when out.frame_due
    w.truth()                            # ground truth (scoring and tests only)

Commands take effect from the next tick. The clock starts at stamp 0, which is also frame 0's
trigger; frame k >= 1 triggers at the first tick whose time is >= k / camera_rate_hz (periods of
33 and 34 ms at 30 Hz), and step() reports it with frame_due.

Rig (built at the eye's rest pose): the neutral probe axis is tilted `tool_tilt_deg` from vertical;
the true (bent) beam meets the surface at the aim point with the true tip `neutral_standoff_mm` above
it along the beam; the handle frame sits `handle_back_mm` up the axis from the platform. The RCM is a
virtual point on the neutral axis `rcm_height_above_surface_mm` above the slide, or for the phantom
the sclerotomy, where the neutral axis leaves the sphere.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, is_dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from . import streams
from .asap import Asap, AsapSample
from .cameras import make_cameras
from .eye import Eye
from .geometry import minimal_rotation, quat_from_matrix, ray_sphere
from .hand import BLOCK_TICKS, HandMotion, ManualOperator
from .laser import Burn, Laser, LaserEvent
from .manipulator import Manipulator, StewartManipulator
from .params import SimParams, load_scenario, sim_params
from .render import FrameState, PostopMapping, Renderer, distort_points
from .texture import make_texture
from .tool import Tool, ToolFlex


@dataclass(frozen=True, slots=True)
class StepOutput:
    stamp_ns: int
    asap: AsapSample
    frame_due: bool                        # the cameras triggered at this tick
    frame_index: int                       # latest triggered frame (this tick's when frame_due)
    laser_events: tuple[LaserEvent, ...]   # pulses that started at this tick
    saturated: bool                        # manipulator goal clipped at the workspace's edge


@dataclass(frozen=True)
class BurnTruth:
    burn_id: int
    stamp_ns: int
    center_mm: np.ndarray        # ASAP frame, at firing
    center_now_mm: np.ndarray    # ASAP frame now (moved with the eye)
    center_eye_mm: np.ndarray
    center_uv_mm: np.ndarray
    normal_eye: np.ndarray


@dataclass(frozen=True)
class Truth:
    stamp_ns: int
    frame_index: int
    frame_stamp_ns: int
    tip_mm: np.ndarray
    beam_dir: np.ndarray
    beam_hit_mm: np.ndarray | None
    beam_hit_uv_mm: np.ndarray | None
    tip_offset_mm: np.ndarray     # true offset, platform frame
    platform_p_mm: np.ndarray
    platform_R: np.ndarray
    platform_q_xyzw: np.ndarray
    handle_p_mm: np.ndarray
    handle_R: np.ndarray
    handle_q_xyzw: np.ndarray
    eye_T: np.ndarray             # eye frame -> ASAP, 4x4
    surface: dict
    M_left: np.ndarray
    M_right: np.ndarray
    burns: tuple[BurnTruth, ...]
    workspace_saturated: bool
    frame_saturated: bool         # the latest frame is blinded by a pulse
    laser_firing: bool
    rcm_mm: np.ndarray
    neutral_tip_mm: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and numbers (for JSON or a message)."""
        def conv(x):
            if isinstance(x, np.ndarray):
                return x.tolist()
            if is_dataclass(x):
                return {k: conv(v) for k, v in asdict(x).items()}
            if isinstance(x, dict):
                return {k: conv(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [conv(v) for v in x]
            return x
        return {k: conv(getattr(self, k)) for k in self.__dataclass_fields__}


def _frame_period(rate_hz: float, tick_ns: int) -> Fraction:
    """Frame period in ticks, exactly (30 Hz at 1 ms: 100/3)."""
    return Fraction(10 ** 9) / (Fraction(rate_hz).limit_denominator(10 ** 6) * tick_ns)


class World:
    def __init__(self, params: SimParams, seed: int = 0, scenario: str = ""):
        self.params = p = params
        self.seed = int(seed)
        self.scenario = scenario
        self.tick_ns = p.time.tick_ns
        self.dt_s = p.time.tick_ns * 1e-9
        rz = p.realism
        self.tool = Tool.from_params(p.tool, seed, rz.bent_fibre)
        self._flex = ToolFlex(rz.tool_flex, self.tool.l0_mm, self.dt_s) if rz.tool_flex.enabled else None
        self.eye = Eye(p.eye, seed, rz.cockle)
        self._build_rig()
        self.cameras = make_cameras(p.cameras)
        tex_params = p.render.paper if p.eye.texture == "paper" else p.render.retina
        self._burn_bgr = tex_params.burn_bgr
        self.texture = make_texture(p.eye.texture, tex_params, p.render.texture_extent_mm, p.render.texel_um, seed)
        self.renderer = Renderer(p.render, self.cameras, self.eye, self.texture, self.tool.shaft_diameter_mm, seed,
                                 p.realism)
        self.hand = HandMotion(p.hand, self.dt_s, seed)
        self.operator = ManualOperator(p.operator, seed) if p.operator.enabled else None
        if rz.stewart.enabled:
            self.manipulator = StewartManipulator(p.manipulator, rz.stewart, self.dt_s, self._R_n, self._p_n,
                                                  self.tool.offset_mm, self.tool.nominal_offset_mm)
        else:
            self.manipulator = Manipulator(p.manipulator, self.dt_s, self._R_n, self._p_n, self.tool.offset_mm,
                                           self.tool.nominal_offset_mm)
        self.asap = Asap(p.asap, seed, rz, self.dt_s)
        self.laser = Laser(p.laser, p.time.exposure_s, rz.laser, self.dt_s, seed)
        self._smear_on = rz.burn_smear.enabled
        self._smear: dict | None = None    # the pulse in progress: its burn, spot shape and the beam's path
        ft = rz.frame_timing
        self._lag_ticks = int(round(ft.content_lag_ms * 1e-3 / self.dt_s)) if ft.enabled else 0
        self._drop_p = ft.drop_probability if ft.enabled else 0.0
        self._drop_g = streams.rng(seed, "frame_drop")
        self._late_p = ft.late_probability if ft.enabled else 0.0
        self._late_max_ticks = max(1, int(ft.late_max_ms * 1e-3 / self.dt_s))
        self._late_g = streams.rng(seed, "frame_late")
        self.frame_late_ticks = 0      # how many ticks after its trigger the latest frame is handed over
        self._blur_n = rz.motion_blur.samples if rz.motion_blur.enabled else 1
        self._exp_ticks = max(1, int(round(p.time.exposure_s / self.dt_s)))
        # the scene's recent past (tip, beam direction, platform pose) for lagged and blurred frames
        self._hist_len = self._lag_ticks + self._exp_ticks + 2
        self._hist: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.frames_dropped = 0
        self._period = _frame_period(p.time.camera_rate_hz, p.time.tick_ns)
        self._n = 0
        self.frame_index = 0
        self._triggers = 0
        self.frame_stamp_ns = 0
        self._next_frame_tick = math.ceil(self._period)
        self._hk = BLOCK_TICKS
        self._Rh_blk = np.broadcast_to(self._R_h0, (BLOCK_TICKS, 3, 3))
        self._ph_blk = np.broadcast_to(self._p_h0, (BLOCK_TICKS, 3))
        self._update_pose(self._R_h0, self._p_h0.copy())
        if self._flex is not None:
            self._flex.restart()

    @classmethod
    def from_scenario(cls, scenario: str | Path = "clamped", seed: int = 0,
                      overrides: Mapping[str, Any] | None = None, fidelity: str = "ideal") -> "World":
        """World from configs/scenarios/<scenario>.yaml (or a path) on a fidelity profile
        (`realistic`, `ideal`, or `realistic-<effect>-...` with those effects off); `overrides`
        merge into `sim:`."""
        doc = load_scenario(scenario, fidelity)
        return cls(sim_params(doc, overrides), seed, str(doc.get("name", scenario)))

    # ------------------------------------------------------------------------------------- rig

    def _build_rig(self) -> None:
        r = self.params.rig
        A = self.eye.rest_point_below(np.asarray(r.aim_point_xy_mm, float))
        tilt, az = math.radians(r.tool_tilt_deg), math.radians(r.tool_azimuth_deg)
        d0 = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), -math.cos(tilt)])
        R_N0 = minimal_rotation(np.array([0.0, 0.0, 1.0]), d0)  # platform +z onto the nominal axis
        d_true = R_N0 @ self.tool.beam_axis
        T0 = A - r.neutral_standoff_mm * d_true
        p_N0 = T0 - R_N0 @ self.tool.offset_mm
        self._R_h0 = R_N0
        self._p_h0 = p_N0 - r.handle_back_mm * d0
        self._R_n = np.eye(3)
        self._p_n = np.array([0.0, 0.0, r.handle_back_mm])
        self.aim_point_mm = A
        self.neutral_tip_mm = T0
        self.neutral_beam_dir = d_true
        if self.eye.kind == "plane":
            n = self.eye.R_rest[:, 2]
            self.rcm_mm = A - (r.rcm_height_above_surface_mm / abs(float(d_true @ n))) * d_true
        else:  # the sclerotomy: where the neutral axis, followed up from the aim point, leaves the sphere
            s = ray_sphere(A, -d_true, self.eye.centre_w, self.eye.radius_mm, far=True)
            self.rcm_mm = A - s * d_true

    # -------------------------------------------------------------------------------- commands

    @property
    def stamp_ns(self) -> int:
        return self._n * self.tick_ns

    @property
    def t_s(self) -> float:
        return self._n * self.dt_s

    def set_goal(self, tip_mm, rcm_mm, offset_mm=None) -> None:
        """Latest tip goal, RCM (ASAP mm) and the tool offset the commander assumes (platform frame).

        The Micron closes its loop on what ASAP measures (paper II.A): a goal in ASAP coordinates is
        reached in ASAP coordinates, so the platform settles where the tracker's systematic field error
        (realism `asap_field_error`, a translation of the measured pose) makes it *look* at the goal.
        Driving the true pose to the goal instead left a steady gap of the field error that a law
        from the measured tip (the paper's eq. 13) could never close. Zero on the ideal rig."""
        shift = self.asap.field_error_mm(self._p_p)
        self.manipulator.set_goal(np.asarray(tip_mm, float) - shift, np.asarray(rcm_mm, float) - shift, offset_mm)

    def set_enabled(self, enabled: bool) -> None:
        """Servo on/off (off, or locked in the manual scenario: neutral pose relative to the handle)."""
        self.manipulator.enabled = bool(enabled)

    @property
    def enabled(self) -> bool:
        return self.manipulator.enabled and not self.manipulator.p.locked

    def set_laser_armed(self, armed: bool) -> None:
        self.laser.armed = bool(armed)
        if not armed:
            self.laser.pending = None  # disarming always wins

    @property
    def laser_armed(self) -> bool:
        return self.laser.armed

    def request_fire(self) -> int | None:
        """Fire a pulse from the next tick; the burn id, or None (not armed, pulse in progress)."""
        return self.laser.request(self.stamp_ns, self.tick_ns)

    def set_operator_targets(self, targets_mm) -> None:
        """Targets shown to the manual operator (ASAP mm, (N, 3)); they stay fixed on the surface."""
        if self.operator is None:
            raise RuntimeError(f"scenario {self.scenario!r} has no manual operator")
        pose = self.eye.pose(self.t_s)
        self.operator.set_targets(pose.to_eye(np.asarray(targets_mm, float).reshape(-1, 3)), self.t_s)

    # ------------------------------------------------------------------------------------ step

    def _refill_hand(self) -> None:
        trans, rot = self.hand.next_block(BLOCK_TICKS)
        Rexp = Rotation.from_rotvec(rot).as_matrix()
        # rotational tremor turns the handle about the neutral tip, so the tip moves by `trans` alone
        arm = self._p_h0 - self.neutral_tip_mm
        self._Rh_blk = Rexp @ self._R_h0
        self._ph_blk = self.neutral_tip_mm + Rexp @ arm + trans
        self._hk = 0

    def _update_pose(self, R_h: np.ndarray, p_h: np.ndarray) -> None:
        m = self.manipulator
        self._R_h, self._p_h = R_h, p_h
        self._R_p = R_h @ m.R_rel
        self._p_p = p_h + R_h @ m.p_rel
        self._tip = self._p_p + self._R_p @ self.tool.offset_mm
        self._dir = self._R_p @ self.tool.beam_axis
        if self._flex is not None:   # the probe bends under its weight and the mount's acceleration
            self._flex.step(self._p_p)
            bend_mm, self._dir = self._flex.bend(self._R_p @ self.tool.axis, self._dir)
            self._tip = self._tip + bend_mm
        hist = getattr(self, "_hist", None)
        if hist is not None:
            hist.append((self._tip, self._dir, self._R_p, self._p_p))
            if len(hist) > self._hist_len:
                del hist[0]

    def _voluntary_beam(self, offset_mm: np.ndarray, t_s: float) -> np.ndarray | None:
        """Beam hit with the (locked) handle at neutral + a voluntary offset, no tremor."""
        hit = self.eye.intersect(self.neutral_tip_mm + offset_mm, self.neutral_beam_dir, t_s)
        return None if hit is None else hit[0]

    def step(self) -> StepOutput:
        self._n += 1
        stamp = self._n * self.tick_ns
        t = self._n * self.dt_s
        if self._hk >= BLOCK_TICKS:
            if self.hand.still:
                self._hk = 0
            else:
                self._refill_hand()
        R_h, p_h = self._Rh_blk[self._hk], self._ph_blk[self._hk]
        self._hk += 1
        op = self.operator
        if op is not None:
            p_h = p_h + op.offset_mm(t)
        self.manipulator.step(R_h, p_h)
        self._update_pose(R_h, p_h)

        events: tuple[LaserEvent, ...] = ()
        if self._smear is not None:
            self._smear_step(stamp, t)
        if self.laser.due():
            events = (self._fire(stamp, t),)
        if op is not None and op.due(t):
            beam = self._voluntary_beam(op.planned_end_mm(), t)
            tgt = op.target_e
            if beam is not None and tgt is not None:
                op.decide(t, self.eye.pose(t).to_world(tgt) - beam)
            else:
                op.skip()

        frame_due = self._n == self._next_frame_tick
        if frame_due:
            self._triggers += 1
            self._next_frame_tick = math.ceil((self._triggers + 1) * self._period)
            if self._drop_p > 0.0 and self._drop_g.random() < self._drop_p:
                frame_due = False          # the cameras missed this trigger: no frame at all
                self.frames_dropped += 1
            else:
                self.frame_index += 1
                self.frame_stamp_ns = stamp
                self.frame_late_ticks = (int(self._late_g.integers(1, self._late_max_ticks + 1))
                                         if self._late_p > 0.0 and self._late_g.random() < self._late_p else 0)
        sample = self.asap.measure(stamp, self._R_p, self._p_p, R_h, p_h)
        return StepOutput(stamp, sample, frame_due, self.frame_index, events, self.manipulator.saturated)

    def run(self, ticks: int) -> StepOutput:
        """Step `ticks` times; the last output."""
        out = None
        for _ in range(ticks):
            out = self.step()
        return out

    def _fire(self, stamp: int, t: float) -> LaserEvent:
        las = self.laser
        bid = las.pending
        las.pending = None
        las.pulse_starts_ns.append(stamp)
        # the treatment beam runs beside the aiming beam (realism `laser`: treatment_offset_um)
        hit = self.eye.intersect(self._tip + self._R_p @ las.treatment_offset_p_mm, self._dir, t)
        if hit is not None:
            X_w, X_e = hit
            burn = Burn(bid, stamp, X_w, X_e, X_e[:2].copy(), self.eye.normal_eye(X_e))
            las.burns.append(burn)
            diameter_mm, stretch, angle_rad = las.next_spot_shape()
            self.texture.draw_burn(burn.center_uv_mm, diameter_mm, self.params.render.burn_edge_um * 1e-3,
                                   self._burn_bgr, stretch, angle_rad)
            if self._smear_on:
                self._smear = {"index": len(las.burns) - 1, "shape": (diameter_mm, stretch, angle_rad),
                               "path": [X_e.copy()], "end_ns": stamp + las.pulse_ns}
        if self.operator is not None:
            self.operator.on_burn(t)
        return LaserEvent(stamp, bid, las.pulse_ns)

    def burn_final(self, index: int) -> bool:
        """Whether burn `index` of the laser's list is complete (not a smear still being laid down)."""
        return self._smear is None or self._smear["index"] != index

    def _smear_step(self, stamp: int, t: float) -> None:
        """The pulse goes on where the beam is now (realism `burn_smear`); at its end the burn is the
        union of the spots along the path (drawn every fifth of a diameter) and its centre the path's mean."""
        sm, las = self._smear, self.laser
        if stamp < sm["end_ns"]:
            hit = self.eye.intersect(self._tip + self._R_p @ las.treatment_offset_p_mm, self._dir, t)
            if hit is not None:
                sm["path"].append(hit[1].copy())
            return
        self._smear = None
        path = np.asarray(sm["path"], float)
        diameter_mm, stretch, angle_rad = sm["shape"]
        last = path[0]
        for k in range(1, len(path)):
            if np.linalg.norm(path[k, :2] - last[:2]) >= 0.2 * diameter_mm or (k == len(path) - 1 and k > 0
                                                                                and np.any(path[k] != last)):
                self.texture.draw_burn(path[k, :2], diameter_mm, self.params.render.burn_edge_um * 1e-3,
                                       self._burn_bgr, stretch, angle_rad)
                last = path[k]
        old = las.burns[sm["index"]]
        centre_e = path.mean(axis=0)
        las.burns[sm["index"]] = Burn(old.burn_id, old.stamp_ns, self.eye.pose(t).to_world(centre_e), centre_e,
                                      centre_e[:2].copy(), self.eye.normal_eye(centre_e))

    # ---------------------------------------------------------------------------------- images

    def _beam_hit(self, t_s: float):
        return self.eye.intersect(self._tip, self._dir, t_s)

    def _hit_or_none(self, tip, d, t_s):
        h = self.eye.intersect(tip, d, t_s)
        return None if h is None else h[0]

    def frame_state(self) -> FrameState:
        """The scene the latest frame shows: `content_lag_ms` before its stamp, with the beam's positions
        over the exposure before that (realism `frame_timing`, `motion_blur`)."""
        t = self.t_s
        hist = self._hist
        i = max(0, len(hist) - 1 - self._lag_ticks)
        tip, d = hist[i][0], hist[i][1]
        t_img = t - (len(hist) - 1 - i) * self.dt_s
        hit = self.eye.intersect(tip, d, t_img)
        blur = ()
        if self._blur_n > 1:
            idx = np.linspace(max(0, i - self._exp_ticks + 1), i, self._blur_n).round().astype(int)
            blur = tuple((hist[k][0], hist[k][1], self._hit_or_none(hist[k][0], hist[k][1], t_img)) for k in idx)
        return FrameState(self.frame_index, self.eye.pose(t_img), tip, d,
                          None if hit is None else hit[0], self.laser.frame_saturated(self.frame_stamp_ns), blur)

    def render_pair(self) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) bgr8 images of the current scene for the latest frame (call when frame_due)."""
        return self.renderer.render(self.frame_state())

    def postop_photo(self) -> np.ndarray:
        """The post-operative photograph the lab takes: the left camera's view of the surface now, the
        probe withdrawn and the aiming beam off (bgr8, distortion and noise as any frame)."""
        st = FrameState(self.frame_index + 1, self.eye.pose(self.t_s), self._tip, self._dir, None, False, ())
        return self.renderer.render_camera(0, st, with_tool=False)

    def postop_burns_px(self) -> tuple[list[int], np.ndarray]:
        """Where the post-operative photograph shows each burn's true centre: its burn ids and (N, 2)
        left-camera pixels (the eye as it is now; lens distortion as the photograph has it). Scoring
        reads the target error from them the way it reads it from the photograph, without the detector."""
        pose = self.eye.pose(self.t_s)
        burns = self.laser.burns
        if not burns:
            return [], np.zeros((0, 2))
        X = np.array([pose.to_world(b.center_eye_mm) for b in burns])
        return [int(b.burn_id) for b in burns], self.image_px(0, X)

    def image_px(self, ci: int, X_mm) -> np.ndarray:
        """Where camera ci's image shows ASAP points X_mm (N, 3): the true camera and, on a rig that
        has it, the lens distortion. (N, 2) pixels; for scoring, tests and benches."""
        cam = self.cameras[ci]
        uv = cam.project(np.asarray(X_mm, float).reshape(-1, 3))
        dist = self.params.realism.distortion
        if dist.enabled:
            uv = distort_points(cam, dist, ci, uv)
        return np.asarray(uv, float).reshape(-1, 2)

    def postop_image(self, half_extent_mm: float = 4.0, mm_per_px: float | None = None,
                     centre_uv_mm=None) -> tuple[np.ndarray, PostopMapping]:
        """Top-down scan of the surface (burns only) in eye-frame (x, y), and its pixel mapping."""
        if centre_uv_mm is None:  # centred on the aim point (the pattern's centre at rest)
            centre_uv_mm = self.eye.rest_pose.to_eye(self.aim_point_mm)[:2]
        return self.renderer.postop(centre_uv_mm, half_extent_mm, mm_per_px)

    # ----------------------------------------------------------------------------------- truth

    def truth(self) -> Truth:
        t = self.t_s
        pose = self.eye.pose(t)
        hit = self._beam_hit(t)
        burns = tuple(BurnTruth(b.burn_id, b.stamp_ns, b.center_mm.copy(), pose.to_world(b.center_eye_mm),
                                b.center_eye_mm.copy(), b.center_uv_mm.copy(), b.normal_eye.copy())
                      for b in self.laser.burns)
        return Truth(
            stamp_ns=self.stamp_ns, frame_index=self.frame_index, frame_stamp_ns=self.frame_stamp_ns,
            tip_mm=self._tip.copy(), beam_dir=self._dir.copy(),
            beam_hit_mm=None if hit is None else hit[0].copy(),
            beam_hit_uv_mm=None if hit is None else hit[1][:2].copy(),
            tip_offset_mm=self.tool.offset_mm.copy(),
            platform_p_mm=self._p_p.copy(), platform_R=self._R_p.copy(), platform_q_xyzw=quat_from_matrix(self._R_p),
            handle_p_mm=np.array(self._p_h), handle_R=np.array(self._R_h), handle_q_xyzw=quat_from_matrix(self._R_h),
            eye_T=pose.T, surface=self.eye.describe(t),
            M_left=self.cameras[0].M, M_right=self.cameras[1].M, burns=burns,
            workspace_saturated=self.manipulator.saturated,
            frame_saturated=self.laser.frame_saturated(self.frame_stamp_ns),
            laser_firing=self.laser.firing(self.stamp_ns),
            rcm_mm=self.rcm_mm.copy(), neutral_tip_mm=self.neutral_tip_mm.copy())


__all__ = ["World", "StepOutput", "Truth", "BurnTruth"]
