"""Camera images (800x600 bgr8) of the surface, burns, aiming beam and probe; and the post-op scan.

Per camera: the surface albedo is resampled into the image (plane: one homography, cv2.warpPerspective;
sphere: the per-pixel ray-sphere hit points are fixed in the world because the eye only rotates about
its centre, so each frame is one cv2.transform to texture coordinates and a cv2.remap); lit by the
microscope with mild vignetting; the aiming beam adds a Gaussian footprint (the beam's cross-section
where it meets the surface) scaled by the local albedo, so it is dim on a burn; the probe shaft
occludes what is behind it; the laser flash saturates the frame; sensor noise is seeded by
(seed, camera, frame) only.

On the realistic rig (realism effects, each switchable): the beam is averaged over its positions
during the exposure (`motion_blur`), speckled and given a scatter halo (`looks`); the probe shows
stronger glare, a glowing fibre end and a bevelled end face (`looks`) and is blurred by its height
above the focal plane, the surface (`defocus`); the finished image is warped by the lens's
distortion (`distortion`, OpenCV's radial-tangential model, by cv2.remap with a map built once);
the slide's cockle moves the beam's footprint (`cockle`, through Eye.height_mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import streams
from .cameras import Camera
from .eye import Eye, EyePose
from .geometry import ray_sphere_batch
from .params import RealismParams, RenderParams
from .texture import SurfaceTexture


@dataclass(frozen=True)
class FrameState:
    """What a frame shows: the scene at its trigger tick."""
    frame_index: int
    eye_pose: EyePose
    tip_mm: np.ndarray
    beam_dir: np.ndarray
    beam_hit_mm: np.ndarray | None
    saturated: bool
    beam_samples: tuple = ()    # (tip, direction) over the exposure, for motion blur ('' : none)


@dataclass(frozen=True)
class PostopMapping:
    """Post-operative image pixels (column, row) <-> surface (u, v) mm (eye-frame x, y).

    Column c is at u = origin_uv_mm[0] + c * mm_per_px; row r at v = origin_uv_mm[1] - r * mm_per_px
    (v runs up the image, as seen from above: `v_up`).
    """
    mm_per_px: float
    origin_uv_mm: tuple[float, float]  # (u, v) of pixel (0, 0)'s centre
    width_px: int
    height_px: int
    v_up: bool = True

    @property
    def uv_from_px(self) -> np.ndarray:
        s = self.mm_per_px
        return np.array([[s, 0.0, self.origin_uv_mm[0]], [0.0, -s, self.origin_uv_mm[1]], [0.0, 0.0, 1.0]])

    @property
    def px_from_uv(self) -> np.ndarray:
        return np.linalg.inv(self.uv_from_px)

    def to_uv(self, px: np.ndarray) -> np.ndarray:
        px = np.asarray(px, float)
        return np.stack([self.origin_uv_mm[0] + px[..., 0] * self.mm_per_px,
                         self.origin_uv_mm[1] - px[..., 1] * self.mm_per_px], axis=-1)

    def to_px(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float)
        return np.stack([(uv[..., 0] - self.origin_uv_mm[0]) / self.mm_per_px,
                         (self.origin_uv_mm[1] - uv[..., 1]) / self.mm_per_px], axis=-1)


def distortion_map(cam: Camera, p, ci: int) -> tuple[np.ndarray, np.ndarray]:
    """remap() maps: for each pixel of the distorted image, where it lies in the pinhole image.

    The coefficients come from the shift at the image corner: k1 = shift / (f r_c^3) with r_c the
    corner's normalised radius; p1 = p2 = tangential / (3 f r_c^2) (about that shift at the corner).
    """
    f = cam.focal_px
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    r_c = math.hypot(max(cx, cam.width_px - cx), max(cy, cam.height_px - cy)) / f
    k1 = p.corner_shift_px[ci] / (f * r_c ** 3)
    t = p.tangential_px[ci] / (3.0 * f * r_c ** 2)
    dist = np.array([k1, 0.0, t, t, 0.0])
    u, v = np.meshgrid(np.arange(cam.width_px, dtype=np.float64), np.arange(cam.height_px, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, cam.K, dist, None, cam.K)
    und = und.reshape(cam.height_px, cam.width_px, 2).astype(np.float32)
    # fixed-point maps: remap runs several times faster on them (1/32 px interpolation steps)
    return cv2.convertMaps(np.ascontiguousarray(und[..., 0]), np.ascontiguousarray(und[..., 1]), cv2.CV_16SC2)


def distort_points(cam: Camera, p, ci: int, uv: np.ndarray) -> np.ndarray:
    """Where pinhole pixels land in the distorted image (for tests and truth overlays)."""
    f = cam.focal_px
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    r_c = math.hypot(max(cx, cam.width_px - cx), max(cy, cam.height_px - cy)) / f
    k1 = p.corner_shift_px[ci] / (f * r_c ** 3)
    t = p.tangential_px[ci] / (3.0 * f * r_c ** 2)
    x = (np.asarray(uv, float) - [cx, cy]) / f
    r2 = (x ** 2).sum(axis=-1, keepdims=True)
    xd = x * (1 + k1 * r2)
    xd[..., 0:1] += 2 * t * x[..., 0:1] * x[..., 1:2] + t * (r2 + 2 * x[..., 0:1] ** 2)
    xd[..., 1:2] += t * (r2 + 2 * x[..., 1:2] ** 2) + 2 * t * x[..., 0:1] * x[..., 1:2]
    return xd * f + [cx, cy]


class Renderer:
    def __init__(self, p: RenderParams, cameras: tuple[Camera, Camera], eye: Eye, texture: SurfaceTexture,
                 shaft_diameter_mm: float, seed: int, realism: RealismParams | None = None):
        self.p = p
        self.rz = realism
        self._looks = realism.looks if realism is not None and realism.looks.enabled else None
        self._defocus = realism.defocus if realism is not None and realism.defocus.enabled else None
        self._maps = ([distortion_map(c, realism.distortion, i) for i, c in enumerate(cameras)]
                      if realism is not None and realism.distortion.enabled else None)
        self.cameras = cameras
        self.eye = eye
        self.texture = texture
        self.shaft_diameter_mm = shaft_diameter_mm
        self.seed = seed
        self._gain = [self._gain_map(c) for c in cameras]
        self._noise = [np.empty((c.height_px, c.width_px), np.float32) for c in cameras]
        self._kinv = [np.linalg.inv(c.K) for c in cameras]
        self._beam_col = np.asarray(p.beam.color_bgr, np.float32) * np.float32(p.beam.peak)
        self._shaft = np.asarray(p.shaft.color_bgr, np.float32)
        self._shaft_hi = np.asarray(p.shaft.highlight_bgr, np.float32)
        sat = np.asarray(p.saturation.tint_bgr, np.float32)
        self._sat = [np.broadcast_to(sat, (c.height_px, c.width_px, 3)).copy() for c in cameras]
        if eye.kind == "sphere":
            self._pts = [self._sphere_points(c) for c in cameras]
            self._xyz = [tuple(np.ascontiguousarray(pts[..., k]) for k in range(3)) for pts in self._pts]

    # ---------------------------------------------------------------------------------- set-up

    def _gain_map(self, cam: Camera) -> np.ndarray:
        h, w = cam.height_px, cam.width_px
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        r2 = ((u - 0.5 * (w - 1)) ** 2 + (v - 0.5 * (h - 1)) ** 2) / (0.25 * (w * w + h * h))
        g = self.p.exposure_gain * (1.0 - self.p.vignetting * r2)
        return cv2.merge([g, g, g])

    def _sphere_points(self, cam: Camera) -> np.ndarray:
        """World points where each pixel's ray meets the phantom's far wall (fixed as the eye turns)."""
        d = cam.pixel_rays()
        s = ray_sphere_batch(cam.C[None, None, :], d, self.eye.centre_w, self.eye.radius_mm)
        pts = cam.C + d * s[..., None]
        pts[~np.isfinite(s)] = self.eye.centre_w + np.array([0.0, 0.0, 1e3])  # off the texture: dark
        return pts.astype(np.float32)

    # --------------------------------------------------------------------------------- surface

    def _albedo_image(self, ci: int, pose: EyePose) -> np.ndarray:
        cam, lvl = self.cameras[ci], self.texture.render_level
        size = (cam.width_px, cam.height_px)
        if self.eye.kind == "plane":
            E = np.zeros((4, 3))
            E[:3, 0], E[:3, 1], E[:3, 2], E[3, 2] = pose.R_we[:, 0], pose.R_we[:, 1], pose.t_we, 1.0
            H = cam.M @ E @ lvl.uv_from_tex  # texel -> pixel
            return cv2.warpPerspective(lvl.albedo, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        # texel coordinates are affine in the world point: j = a . X + b, i = c . X + d
        RT, t, s = pose.R_we.T, pose.t_we, lvl.texel_mm
        a, b = RT[0] / s, -(RT[0] @ t + lvl.u0_mm) / s
        c, d = -RT[1] / s, (RT[1] @ t + lvl.v0_mm) / s
        X, Y, Z = self._xyz[ci]
        mx = cv2.scaleAdd(Z, float(a[2]), cv2.addWeighted(X, float(a[0]), Y, float(a[1]), float(b)))
        my = cv2.scaleAdd(Z, float(c[2]), cv2.addWeighted(X, float(c[0]), Y, float(c[1]), float(d)))
        return cv2.remap(lvl.albedo, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _surface_points(self, ci: int, pose: EyePose, u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
        """World surface points seen by pixels [v0:v1, u0:u1]."""
        cam = self.cameras[ci]
        if self.eye.kind == "sphere":
            return self._pts[ci][v0:v1, u0:u1].astype(np.float64)
        uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
        pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        d = pix @ (self._kinv[ci].T @ cam.R)  # pixel -> world ray direction (unnormalised)
        n, P0 = pose.R_we[:, 2], pose.t_we
        s = ((P0 - cam.C) @ n) / (d @ n)
        return cam.C + d * s[..., None]

    # ------------------------------------------------------------------------------------ beam

    def _add_beam(self, ci: int, alb: np.ndarray, st: FrameState) -> None:
        """The beam's reflection scales with the albedo it lands on: alb *= 1 + irradiance * colour."""
        cam = self.cameras[ci]
        X = st.beam_hit_mm
        ub, vb = cam.project(X)
        sigma_mm = self.p.beam.sigma_um * 1e-3
        # 5 sigma (or the halo's 3), stretched by up to 1/cos(incidence) on the oblique surface, plus the
        # beam's travel during the exposure
        reach = 5.0 if self._looks is None else max(5.0, 3.0 * self._looks.halo_sigma_factor)
        half = int(math.ceil(reach * sigma_mm * cam.focal_px / float(cam.depth(X)) * 1.4)) + 2
        hits = [s[2] for s in st.beam_samples if s[2] is not None]
        if hits:
            half += int(math.ceil(float(np.linalg.norm(cam.project(np.asarray(hits)) - np.array([ub, vb]), axis=1).max())))
        u0, u1 = max(0, int(ub) - half), min(cam.width_px, int(ub) + half + 1)
        v0, v1 = max(0, int(vb) - half), min(cam.height_px, int(vb) + half + 1)
        if u0 >= u1 or v0 >= v1:
            return
        P = self._surface_points(ci, st.eye_pose, u0, v0, u1, v1)
        if self.eye.has_height:  # the cockled slide: the footprint falls on the true height
            n, pose = st.eye_pose.R_we[:, 2], st.eye_pose
            P = P + self.eye.height_mm(pose.to_eye(P)[..., :2])[..., None] * n
        samples = st.beam_samples or ((st.tip_mm, st.beam_dir, X),)
        irr = np.zeros(P.shape[:2], np.float32)
        lk = self._looks
        for tip, d, *_ in samples:
            D = P - tip
            along = D @ d
            perp2 = np.einsum("...i,...i->...", D, D) - along * along
            one = np.exp(-perp2 / (2.0 * sigma_mm * sigma_mm))
            if lk is not None:  # scatter in the paper: a wide, faint halo around the core
                s2 = (lk.halo_sigma_factor * sigma_mm) ** 2
                one = one + lk.halo_fraction / lk.halo_sigma_factor ** 2 * np.exp(-perp2 / (2.0 * s2))
            one[along < 0] = 0.0
            irr += one.astype(np.float32)
        irr *= np.float32(1.0 / len(samples))
        if lk is not None and lk.speckle_contrast > 0:  # speckle: grains ~ a pixel, new each frame
            g = streams.rng(self.seed, "speckle", ci, st.frame_index)
            sp = cv2.GaussianBlur(g.standard_normal(irr.shape).astype(np.float32), (0, 0), 0.8)
            sp *= np.float32(lk.speckle_contrast / (float(sp.std()) + 1e-6))
            irr *= np.maximum(0.0, 1.0 + sp)
        alb[v0:v1, u0:u1] *= 1.0 + irr[..., None] * self._beam_col

    # ------------------------------------------------------------------------------------ tool

    def _add_tool(self, ci: int, alb: np.ndarray, st: FrameState) -> None:
        """The probe shaft, from its tip up the axis out of the field; it hides what is behind it."""
        cam = self.cameras[ci]
        T, d = st.tip_mm, st.beam_dir
        F = T - 40.0 * d  # a point far up the shaft, well outside the field
        p0, p1 = cam.project(T), cam.project(F)
        z0, z1 = float(cam.depth(T)), float(cam.depth(F))
        w0 = cam.focal_px * self.shaft_diameter_mm / z0
        w1 = cam.focal_px * self.shaft_diameter_mm / z1
        L = float(np.linalg.norm(p1 - p0))
        if L < 1e-6:
            return
        e = (p1 - p0) / L
        nrm = np.array([-e[1], e[0]])
        quad = np.array([p0 + nrm * w0 / 2, p1 + nrm * w1 / 2, p1 - nrm * w1 / 2, p0 - nrm * w0 / 2])
        # the probe's flat end face, foreshortened by the viewing angle
        view = (T - cam.C) / np.linalg.norm(T - cam.C)
        minor = 0.5 * w0 * abs(float(view @ d))
        pts_all = np.vstack([quad, p0[None] - e[None] * minor])
        if self._looks is not None and self._looks.bevel_deg > 0:
            pts_all = np.vstack([pts_all, p0[None] - e[None] * (w0 / math.tan(math.radians(max(self._looks.bevel_deg, 5.0))) + 2)])
        lo = np.floor(pts_all.min(axis=0)).astype(int) - 2
        hi = np.ceil(pts_all.max(axis=0)).astype(int) + 3
        x0, y0 = max(0, lo[0]), max(0, lo[1])
        x1, y1 = min(cam.width_px, hi[0]), min(cam.height_px, hi[1])
        if x0 >= x1 or y0 >= y1:
            return
        sh = 4
        k = float(1 << sh)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        off = np.array([x0, y0], float)
        cv2.fillConvexPoly(mask, np.round((quad - off) * k).astype(np.int32), 255, cv2.LINE_AA, sh)
        c = np.round((p0 - off) * k).astype(int)
        ang = math.degrees(math.atan2(e[1], e[0]))
        cv2.ellipse(mask, (int(c[0]), int(c[1])), (int(round(minor * k)), int(round(0.5 * w0 * k))), ang, 0, 360,
                    255, -1, cv2.LINE_AA, sh)
        lk = self._looks
        if lk is not None and lk.bevel_deg > 0:
            # the bevelled end: the face's far half cut back along the shaft by tan(bevel) of the width
            # seen from the side: one edge of the shaft runs on past the other to a point
            cut = w0 / math.tan(math.radians(max(lk.bevel_deg, 5.0)))
            tri = np.array([p0 + nrm * w0 / 2, p0 - nrm * w0 / 2, p0 + nrm * w0 / 2 - e * cut])
            cv2.fillConvexPoly(mask, np.round((tri - off) * k).astype(np.int32), 255, cv2.LINE_AA, sh)
        blur = 0.0
        if self._defocus is not None:  # height of the tip above the focal plane (the surface below it)
            hit = st.beam_hit_mm if st.beam_hit_mm is not None else T
            dz = abs(float(cam.depth(hit)) - z0)
            blur = self._defocus.blur_px_per_mm * max(0.0, dz - 0.5 * self._defocus.depth_of_field_mm)
        if blur > 0.3:
            pad = int(math.ceil(3.0 * blur)) + 1
            x0p, y0p = max(0, x0 - pad), max(0, y0 - pad)
            x1p, y1p = min(cam.width_px, x1 + pad), min(cam.height_px, y1 + pad)
            big = np.zeros((y1p - y0p, x1p - x0p), np.uint8)
            big[y0 - y0p:y0 - y0p + mask.shape[0], x0 - x0p:x0 - x0p + mask.shape[1]] = mask
            mask, x0, y0, x1, y1, off = big, x0p, y0p, x1p, y1p, np.array([x0p, y0p], float)
        rr, cc = np.nonzero(mask)
        if rr.size == 0:
            return
        q = np.stack([cc + x0, rr + y0], axis=1).astype(np.float64) - p0
        t_along = np.clip((q @ e) / L, 0.0, 1.0)
        half_w = 0.5 * (w0 + (w1 - w0) * t_along)
        x = (q @ nrm) / half_w  # -1..1 across the shaft
        # a polished cylinder under coaxial light: specular stripe off-centre, darker limbs
        hl = (np.exp(-((x - 0.3) / 0.28) ** 2) * np.clip(1.0 - x * x, 0.0, 1.0) ** 0.3).astype(np.float32)
        col = self._shaft[None, :] + (self._shaft_hi - self._shaft)[None, :] * hl[:, None]
        if lk is not None:
            # glare: a narrow, bright specular line; the fibre end glows with the aiming beam's red
            glare = np.exp(-((x - 0.35) / 0.08) ** 2).astype(np.float32) * np.float32(lk.glare_gain)
            col = col + glare[:, None]
            tip_d = np.hypot(*(q.T)) / max(w0, 1.0)
            glow = (np.exp(-(tip_d / 0.45) ** 2) * lk.fibre_glow).astype(np.float32)
            col = col + glow[:, None] * self._beam_col[None, :]
        a = (mask[rr, cc].astype(np.float32) * np.float32(1.0 / 255.0))[:, None]
        if blur > 0.3:  # defocus: the probe's layer (colour x coverage, and coverage) blurred together
            layer = np.zeros(mask.shape + (4,), np.float32)
            layer[rr, cc, :3] = col * a
            layer[rr, cc, 3] = a[:, 0]
            layer = cv2.GaussianBlur(layer, (0, 0), blur)
            cov = layer[..., 3:4]
            roi = alb[y0:y1, x0:x1]
            roi[...] = roi * (1.0 - cov) + layer[..., :3]
            return
        yy, xx = rr + y0, cc + x0
        alb[yy, xx] = alb[yy, xx] * (1.0 - a) + col * a

    # ---------------------------------------------------------------------------------- frames

    def render(self, st: FrameState) -> tuple[np.ndarray, np.ndarray]:
        return self.render_camera(0, st), self.render_camera(1, st)

    def render_camera(self, ci: int, st: FrameState, with_tool: bool = True) -> np.ndarray:
        # scene "albedo" (surface, beam, tool) lit by the microscope: radiance = gain * alb + noise
        alb = self._albedo_image(ci, st.eye_pose)
        if st.beam_hit_mm is not None:
            self._add_beam(ci, alb, st)
        if with_tool:
            self._add_tool(ci, alb, st)
        noise = self._noise[ci]
        cv2.setRNGSeed(streams.seed32(self.seed, "sensor", ci, st.frame_index))
        cv2.randn(noise, 0.0, self.p.noise_sigma_dn / 255.0)
        img = cv2.merge([noise, noise, noise])  # luminance noise, same in each channel (assumption)
        cv2.accumulateProduct(alb, self._gain[ci], img)
        if st.saturated:  # the 532 nm flash floods the sensor
            img = cv2.addWeighted(img, self.p.saturation.scene_weight, self._sat[ci], 1.0, 0.0)
        cv2.max(img, 0.0, dst=img)
        out = cv2.convertScaleAbs(img, alpha=255.0)
        if self._maps is not None:
            mx, my = self._maps[ci]
            out = cv2.remap(out, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out



    # ---------------------------------------------------------------------------------- post-op

    def postop(self, centre_uv_mm=(0.0, 0.0), half_extent_mm: float = 4.0,
               mm_per_px: float | None = None) -> tuple[np.ndarray, PostopMapping]:
        """The surface alone (burns, no beam or tool), top-down in surface coordinates, evenly lit."""
        tex = self.texture.full
        s = tex.texel_mm
        mm_per_px = s if mm_per_px is None else float(mm_per_px)
        n = int(round(2.0 * half_extent_mm / mm_per_px))
        origin = (float(centre_uv_mm[0]) - 0.5 * (n - 1) * mm_per_px, float(centre_uv_mm[1]) + 0.5 * (n - 1) * mm_per_px)
        # destination pixel (c, r) -> texel (j, i), an affine map
        j0 = (origin[0] - tex.u0_mm) / s
        i0 = (tex.v0_mm - origin[1]) / s
        k = mm_per_px / s
        A = np.array([[k, 0.0, j0], [0.0, k, i0]])
        src = tex.albedo
        if k > 1.5:  # downscaling: low-pass first so burn edges do not alias
            src = cv2.GaussianBlur(src, (0, 0), 0.5 * k)
        white = (255, 255, 255) if src.dtype == np.uint8 else (1.0, 1.0, 1.0)
        img = cv2.warpAffine(src, A, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=white)
        out = img if img.dtype == np.uint8 else cv2.convertScaleAbs(img, alpha=255.0)
        return out, PostopMapping(mm_per_px, origin, n, n)
