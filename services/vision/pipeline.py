"""The per-frame-pair pipeline and the sample history the calibration and reconstruction draw on.

Pure: images and poses in, results out. The node (node.py) only moves messages.
"""
from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from protocol import messages as m
from services.vision import beam as beam_finder
from services.vision import tip as tip_finder
from services.vision.coarse import CoarseFrame
from services.vision.calibrate import (L0_NOMINAL_MM, CalibrationResult, calibrate, pose_velocities, shift_poses,
                                       tip_positions_mm)
from services.geometry.camera import camera_centre_mm, dlt_projection, reprojection_errors, triangulate
from services.geometry.plane import fit_plane, msac_cost, plane_homography
from services.vision.reconstruct import beam_on_probe_ray_mm

HISTORY_FRAMES = 30 * 120     # two minutes of frame pairs
PLANE_RANSAC_MM = 0.05        # inlier distance for the plane fit: a few times the beam's 3D noise
# The spots on the probe's ray are kept unless their scatter about their plane (MSAC cost) is this many
# times the stereo spots': their depth comes from the pose and the offset, so a pose the frames do not
# show (a lag left, a platform that jerks) scatters them, where stereo needs only the two images.
RAY_SCATTER_RATIO = 2.0
POSE_MEAN_HALF_NS = 10_000_000  # calibration and reconstruction use the ASAP mean over +-10 ms of a trigger


@dataclass
class PairResult:
    beam_left_px: np.ndarray | None
    beam_right_px: np.ndarray | None
    beam_valid: bool
    beam_reason: str
    beam_mm: np.ndarray | None
    tip_left_px: np.ndarray | None
    tip_right_px: np.ndarray | None
    tip_valid: bool
    tip_mm: np.ndarray | None
    tip_left: object = None            # the TipDetections, for the calibration's end-cap correction
    tip_right: object = None
    beam_left: object = None           # the BeamDetections (each image's own reason)
    beam_right: object = None


def _algorithm(name: str) -> str:
    if name not in m.ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(m.ALGORITHMS)}")
    return name


def failed_pair() -> PairResult:
    """The answer for a frame pair whose processing raised: an invalid beam, so nothing fires on it."""
    return PairResult(None, None, False, "processing_error", None, None, None, False, None)


PAIR_DROP_SEQS = 10   # a half pair older than this many triggers is dropped, not kept forever


class FramePairs:
    """Left and right frames matched by trigger seq (the two keys travel apart)."""

    def __init__(self) -> None:
        self.pending: dict[str, dict[int, m.CameraFrame]] = {"left": {}, "right": {}}

    def add(self, frame: m.CameraFrame, side: str):
        """(left, right) once both frames of this trigger are here, else None. `side`: the key's."""
        mine, other = self.pending[side], self.pending["right" if side == "left" else "left"]
        mine[frame.seq] = frame
        partner = other.get(frame.seq)
        if partner is None:
            for d in (mine, other):
                for seq in [s for s in d if s < frame.seq - PAIR_DROP_SEQS]:
                    d.pop(seq)
            return None
        mine.pop(frame.seq)
        other.pop(frame.seq)
        return (frame, partner) if frame.camera == "left" else (partner, frame)

    def discard(self, seq: int) -> None:
        """Forget a trigger's half pair, if one waits."""
        for d in self.pending.values():
            d.pop(seq, None)

    def clear(self) -> None:
        for d in self.pending.values():
            d.clear()


def _px(d) -> np.ndarray | None:
    return np.array([d.u_px, d.v_px], dtype=float) if d.valid else None


def _pair_reason(left: str, right: str) -> str:
    """One reason for the pair: the more telling of the two images' reasons."""
    if left == "ok" and right == "ok":
        return "ok"
    for reason in ("saturated", "low_contrast", "ambiguous", "not_found"):
        if reason in (left, right):
            return reason
    return left if left != "ok" else right


def mean_pose(samples, centre_ns: int, half_ns: int = POSE_MEAN_HALF_NS):
    """(p_mm, R): the mean of the ASAP samples (stamp_ns, p_mm, q_xyzw) within +-half_ns of centre_ns,
    or None when there are none.

    The ASAP's noise is white at 1 kHz, so 21 samples cut it by sqrt(21) (5 -> 1.1 um per axis); a
    centred mean of the scan's smooth motion is biased by a*h^2/6, ~0.03 um at its ~1.5 mm/s^2.
    Used where the frame's pose matters to micrometres and a few ms of delay do not: the calibration
    (the 3D tip of eq. 4) and the probe-ray reconstruction.
    """
    sel = [(p, q) for st, p, q in samples if abs(st - centre_ns) <= half_ns]
    if not sel:
        return None
    return (np.mean([p for p, _ in sel], axis=0),
            Rotation.from_quat(np.array([q for _, q in sel])).mean().as_matrix())


class FramePipeline:
    def __init__(self) -> None:
        self.M_left: np.ndarray | None = None
        self.M_right: np.ndarray | None = None
        self.tip_offset_mm: np.ndarray | None = None
        # the last valid detections, as search hints for the next frame: the beam's pixel (a region
        # of interest), the tip's whole TipDetection (refined straight from its axis and end)
        self.hints: dict[tuple[str, str], np.ndarray | tip_finder.TipDetection | None] = {}

    @property
    def calibrated(self) -> bool:
        return self.M_left is not None

    def set_calibration(self, M_left: np.ndarray, M_right: np.ndarray,
                        tip_offset_mm: np.ndarray | None = None) -> None:
        self.M_left, self.M_right = np.asarray(M_left, float), np.asarray(M_right, float)
        self.tip_offset_mm = None if tip_offset_mm is None else np.asarray(tip_offset_mm, float)

    def forget(self) -> None:
        self.hints.clear()

    def _detect(self, image: np.ndarray, side: str):
        frame = CoarseFrame(image)  # shared by both detectors
        beam = beam_finder.detect_beam(image, self.hints.get((side, "beam")), frame=frame)
        tip = tip_finder.detect_tip(image, self.hints.get((side, "tip")), frame=frame)
        self.hints[(side, "beam")] = _px(beam)
        # the whole detection: the tip is refined straight from its last axis and end (the coarse
        # search runs only when that fails)
        self.hints[(side, "tip")] = tip if tip.valid else None
        return beam, tip

    def process(self, left: np.ndarray, right: np.ndarray) -> PairResult:
        bl, tl = self._detect(left, "left")
        br, tr = self._detect(right, "right")
        beam_ok = bl.valid and br.valid
        tip_ok = tl.valid and tr.valid
        beam_mm = tip_mm = None
        if self.calibrated:
            if beam_ok:
                beam_mm = triangulate(self.M_left, self.M_right, _px(bl)[None], _px(br)[None])[0]
            if tip_ok:
                tip_mm = triangulate(self.M_left, self.M_right, _px(tl)[None], _px(tr)[None])[0]
        return PairResult(_px(bl), _px(br), beam_ok, _pair_reason(bl.reason, br.reason), beam_mm,
                          _px(tl), _px(tr), tip_ok, tip_mm, tl, tr, bl, br)


# The paper's fixed z offset before its joint fit (II.B: "the fixed z-axis offset with a length of
# 56.0 mm"), which the fit brought to 54.15 mm: the paper's algorithm starts from the length it used.
PAPER_FIXED_L0_MM = 56.0


class VisionHistory:
    """Frame-pair results with their platform pose, by stamp: what calibration and reconstruction use."""

    def __init__(self, maxlen: int = HISTORY_FRAMES) -> None:
        self.items: deque = deque(maxlen=maxlen)
        self.mean_poses: dict[int, tuple] = {}   # stamp -> mean_pose around it, once its window is complete
        self.last_stamp_ns = -1
        self.last_calibration: CalibrationResult | None = None
        # the calibration's inlier correspondences (3D tip, left px, right px): the reconstruction
        # refines the matrices with them and the beam's spots (None for a loaded calibration)
        self.calibration_points: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def add(self, stamp_ns: int, res: PairResult, pose) -> None:
        self.items.append((stamp_ns, res, pose))
        self.last_stamp_ns = max(self.last_stamp_ns, stamp_ns)

    def set_mean_pose(self, stamp_ns: int, pose) -> None:
        self.mean_poses[stamp_ns] = pose
        while len(self.mean_poses) > self.items.maxlen:   # stamps come in order: the first is the oldest
            del self.mean_poses[next(iter(self.mean_poses))]

    def velocities(self, stamps_ns) -> tuple[np.ndarray, np.ndarray]:
        """(v_mm_s, w_rad_s) (N, 3) of the platform at these stamps, from the mean poses of the
        neighbouring frames (33 ms apart): what the image lag is fitted and compensated with.
        Only frames between the first and the last stamp count: a frame after the window may or may
        not have its mean pose yet when the request comes, and the answer must not depend on that."""
        if not len(stamps_ns):
            return np.zeros((0, 3)), np.zeros((0, 3))
        lo, hi = min(stamps_ns), max(stamps_ns)
        known = sorted(s for s in self.mean_poses if lo <= s <= hi)
        if len(known) < 2:
            return np.zeros((len(stamps_ns), 3)), np.zeros((len(stamps_ns), 3))
        v, w = pose_velocities(known, [self.mean_poses[s][0] for s in known],
                               [self.mean_poses[s][1] for s in known])
        index = {s: i for i, s in enumerate(known)}
        out_v, out_w = np.zeros((len(stamps_ns), 3)), np.zeros((len(stamps_ns), 3))
        for k, s in enumerate(stamps_ns):
            i = index.get(s)
            if i is not None:
                out_v[k], out_w[k] = v[i], w[i]
        return out_v, out_w

    def lagged(self, stamps_ns, p_mm, R) -> tuple[np.ndarray, np.ndarray]:
        """The poses the frames at these stamps show, with the calibration's image lag."""
        lag = 0.0 if self.last_calibration is None else float(self.last_calibration.image_lag_s)
        if lag == 0.0:
            return np.asarray(p_mm, float), np.asarray(R, float)
        v, w = self.velocities(stamps_ns)
        return shift_poses(p_mm, R, v, w, lag)

    def window(self, start_ns: int, end_ns: int, mean: bool = True):
        """(stamp, result, pose) in the window; the pose is the mean around the trigger when known and
        `mean`, else the ASAP sample filed with the frame."""
        return [(s, r, self.mean_poses.get(s, p) if p is not None and mean else p)
                for s, r, p in self.items if start_ns <= s <= end_ns]

    def calibrate(self, start_ns: int, end_ns: int, calibration_id: int,
                  algorithm: str = "micron") -> tuple[m.Calibration, dict]:
        paper = _algorithm(algorithm) == "paper"
        stamped = [(st, r, p) for st, r, p in self.window(start_ns, end_ns, mean=not paper)
                   if r.tip_valid and p is not None]
        rows = [(r, p) for _, r, p in stamped]
        if len(rows) < 12:
            raise ValueError(f"only {len(rows)} frame pairs with the tip found in both images and a pose "
                             f"between {start_ns} and {end_ns} ns (need 12)")
        p = np.array([pose[0] for _, pose in rows])
        R = np.array([pose[1] for _, pose in rows])
        stamps = [st for st, _, _ in stamped]
        if paper:
            return self.calibrate_paper(stamped, p, R, calibration_id)
        v, w = self.velocities(stamps)
        # The tip detector's end-cap model depends on how the probe faces the camera; the ASAP
        # rotation of each frame says (a fixed guess biases the recovered offset by ~130 um).
        aspects = [tip_finder.end_aspect_for_axis(Ri @ np.array([0.0, 0.0, 1.0])) for Ri in R]
        tl = np.array([tip_finder.tip_px_with_aspect(r.tip_left, a) for (r, _), a in zip(rows, aspects)])
        tr = np.array([tip_finder.tip_px_with_aspect(r.tip_right, a) for (r, _), a in zip(rows, aspects)])
        res = calibrate(p, R, tl, tr, l0_nominal_mm=L0_NOMINAL_MM, v_mm_s=v, w_rad_s=w)
        # Second pass: each camera sees the probe from its own side (+-3.3 deg here), which moves the
        # end-cap correction by ~0.25 px in opposite directions; straight down, that difference became
        # a disparity bias (~0.3 px, ~30 um of depth for the beam). The first pass locates the cameras.
        p_seen, R_seen = shift_poses(p, R, v, w, res.image_lag_s)
        axis = R_seen @ (res.tip_offset_mm / np.linalg.norm(res.tip_offset_mm))
        tips = tip_positions_mm(p_seen, R_seen, res.tip_offset_mm)
        sides = []
        for M, name in ((res.M_left, "tip_left"), (res.M_right, "tip_right")):
            centre = camera_centre_mm(M)
            sides.append(np.array([tip_finder.tip_px_with_aspect(getattr(r, name), tip_finder.end_aspect_for_axis(a, centre, t))
                                   for (r, _), a, t in zip(rows, axis, tips)]))
        tl, tr = sides
        res = dataclasses.replace(calibrate(p, R, tl, tr, l0_nominal_mm=L0_NOMINAL_MM, v_mm_s=v, w_rad_s=w),
                                  algorithm="micron")
        self.last_calibration = res
        keep = res.inlier_mask
        p_seen, R_seen = shift_poses(p, R, v, w, res.image_lag_s)
        self.calibration_points = (tip_positions_mm(p_seen[keep], R_seen[keep], res.tip_offset_mm), tl[keep], tr[keep])
        return self.to_message(res, calibration_id), self._calibration_report(res, stamped, tl, tr)

    def calibrate_paper(self, stamped, p: np.ndarray, R: np.ndarray, calibration_id: int) -> tuple[m.Calibration, dict]:
        """The paper's II.B as written: the tip detections as the detector gives them, each with the ASAP
        sample filed with its frame (no mean over the trigger's window), a DLT per camera with the paper's
        fixed offset [0, 0, 56.0 mm] (`reprojection_before_px`), then eqs. 1-4's joint Nelder-Mead fit of
        (theta_x, theta_y, l0). None of this project's additions: no outlier gate, no image lag, no
        per-camera end-cap correction, no refinement with the beam spots later (calibrate.py)."""
        tl = np.array([r.tip_left_px for _, r, _ in stamped])
        tr = np.array([r.tip_right_px for _, r, _ in stamped])
        res = dataclasses.replace(calibrate(p, R, tl, tr, l0_nominal_mm=PAPER_FIXED_L0_MM, robust=False), algorithm="paper")
        self.last_calibration = res
        self.calibration_points = None     # nothing refines this calibration
        return self.to_message(res, calibration_id), self._calibration_report(res, stamped, tl, tr)

    @staticmethod
    def _calibration_report(res: CalibrationResult, stamped, tl: np.ndarray, tr: np.ndarray) -> dict:
        return {"algorithm": res.algorithm, "samples": res.samples, "inliers": res.inliers,
                "reprojection_px": {"before": res.reprojection_before_px, "after": res.reprojection_after_px},
                "tip_offset_mm": res.tip_offset_mm.tolist(), "offset_std_mm": res.offset_std_mm.tolist(),
                "image_lag_ms": res.image_lag_s * 1e3,
                "converged": bool(res.converged), "notes": list(res.notes),
                # the (corrected) detections the fit used, so a truth check can measure the detector
                "tip_px": {"stamp_ns": [int(st) for st, _, _ in stamped],
                           "left": np.round(tl, 4).tolist(), "right": np.round(tr, 4).tolist()}}

    @staticmethod
    def to_message(res: CalibrationResult, calibration_id: int) -> m.Calibration:
        return m.Calibration(calibration_id=calibration_id, M_left=res.M_left, M_right=res.M_right,
                             tip_offset_mm=res.tip_offset_mm, theta_x_rad=float(res.theta_x_rad),
                             theta_y_rad=float(res.theta_y_rad), l0_mm=float(res.l0_mm),
                             reprojection_before_px=float(res.reprojection_before_px),
                             reprojection_after_px=float(res.reprojection_after_px), samples=int(res.samples),
                             image_lag_s=float(res.image_lag_s))

    def reconstruct(self, start_ns: int, end_ns: int, pipeline: FramePipeline,
                    surface_id: int, algorithm: str = "micron") -> tuple[m.Surface, dict]:
        """The plane of the sweep's beam spots (RANSAC). micron: the spots on the probe's ray unless they
        scatter more than the stereo ones, then the matrices refined with them; paper: the stereo
        triangulation of the spots (eq. 5) alone, and nothing refined."""
        if not pipeline.calibrated:
            raise ValueError("reconstruction needs a calibration first")
        paper = _algorithm(algorithm) == "paper"
        stamped = [(st, r, pose) for st, r, pose in self.window(start_ns, end_ns)
                   if r.beam_valid and r.beam_mm is not None]
        if len(stamped) < 10:
            raise ValueError(f"only {len(stamped)} beam positions between {start_ns} and {end_ns} ns (need 10)")
        posed = [(st, r, pose) for st, r, pose in stamped if pose is not None]
        # a frame whose pose was lost (real time, a dropped sample) just leaves the ray fit
        on_ray = not paper and pipeline.tip_offset_mm is not None and len(posed) >= 10
        if on_ray:
            rows = [(r, pose) for _, r, pose in posed]
            bl, br = np.array([r.beam_left_px for r, _ in rows]), np.array([r.beam_right_px for r, _ in rows])
            # the poses the frames show (the calibration's image lag), then depth from the probe's ray
            # (ASAP), not from the stereo disparity: see beam_on_probe_ray_mm
            p_seen, R_seen = self.lagged([st for st, _, _ in posed], np.array([pose[0] for _, pose in rows]),
                                         np.array([pose[1] for _, pose in rows]))
            pts = beam_on_probe_ray_mm(pipeline.M_left, pipeline.M_right, bl, br, p_seen, R_seen,
                                       pipeline.tip_offset_mm)
        stereo_pts = np.array([r.beam_mm for _, r, _ in (posed if on_ray else stamped)])
        plane = fit_plane(stereo_pts, threshold_mm=PLANE_RANSAC_MM)
        cost = {"stereo": msac_cost(plane, stereo_pts, PLANE_RANSAC_MM)}
        if on_ray:
            ray_plane = fit_plane(pts, threshold_mm=PLANE_RANSAC_MM)
            cost["probe_ray"] = msac_cost(ray_plane, pts, PLANE_RANSAC_MM)
            if cost["probe_ray"] <= RAY_SCATTER_RATIO * cost["stereo"]:
                plane = ray_plane
            else:
                on_ray = False
                pts = stereo_pts
        refined = tip_err_px = None
        if on_ray and self.calibration_points is not None and self.last_calibration is not None:
            keep = plane.inlier_mask
            refined, tip_err_px = self.refine(pts[keep], bl[keep], br[keep])
            pipeline.set_calibration(refined.M_left, refined.M_right, refined.tip_offset_mm)
        H = plane_homography(pipeline.M_left, pipeline.M_right, plane)
        surf = m.Surface(surface_id=surface_id, normal=plane.normal, point_mm=plane.point_mm, axis_u=plane.axis_u,
                         axis_v=plane.axis_v, inliers=int(plane.inlier_count), samples=int(plane.samples),
                         rms_mm=float(plane.rms_mm), H=H)
        report = {"algorithm": "paper" if paper else "micron", "samples": int(plane.samples), "inliers": int(plane.inlier_count),
                  "rms_um": float(plane.rms_mm * 1e3), "points": "probe_ray" if on_ray else "stereo",
                  "scatter_um": {k: float(np.sqrt(v) * 1e3) for k, v in cost.items()},
                  "matrices_refined": refined is not None}
        if refined is not None:
            report["refined_tip_reprojection_px"] = tip_err_px
        return surf, report

    def refine(self, beam_mm: np.ndarray, beam_left_px: np.ndarray,
               beam_right_px: np.ndarray) -> tuple[CalibrationResult, float]:
        """The projection matrices again (DLT), from the calibration's tips plus the beam's spots on
        the probe's ray (3D from the ASAP and the offset, pixels from the beam detector).

        The tips lie 1.2-4.2 mm above the surface and the tip detector is least sure along the
        shaft, where its error follows the probe's tilt; the DLT turned that into a depth-scale
        error of ~1 % (beam 3D error 24 um rms at the surface, 49 um at 4 mm). The beam spots sit
        on the surface itself and the beam detector is unbiased to 0.01 px: with them, 12 um rms
        (on a recorded clamped session; 13 um on frames left out of the fit). The offset stays.
        Also returns the tips' mean reprojection error with the refined matrices (px).
        """
        tips, tl, tr = self.calibration_points
        X = np.vstack([tips, beam_mm])
        M_l = dlt_projection(X, np.vstack([tl, beam_left_px]))
        M_r = dlt_projection(X, np.vstack([tr, beam_right_px]))
        tip_err = float(np.mean(np.concatenate([reprojection_errors(M_l, tips, tl), reprojection_errors(M_r, tips, tr)])))
        res = dataclasses.replace(self.last_calibration, M_left=M_l, M_right=M_r, notes=list(self.last_calibration.notes) + [
            f"matrices refined with {len(beam_mm)} beam spots on the probe's ray; the tips reproject to "
            f"{tip_err:.3f} px with them"])
        self.last_calibration = res
        return res, tip_err
