"""Procedural surface textures in surface millimetres, and burns drawn into them.

The texture is an albedo image (B G R; float32 0..1, or uint8 at full resolution) over a square of the surface (u, v) plane:
column j runs along +u, row i along -v (so it looks like the microscope's view from above), texel
centres at (u0 + j*s, v0 - i*s). Burns are drawn into it, so they move with the eye.

Paper: near-white with low-contrast mottle, grain and fibres. Retina: orange-red with choroidal
mottle and a branching network of darker vessels grown from the border (random walks that fork).
Detail finer than two texels is blurred away, since the camera samples the surface at ~12 um.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import streams
from .params import PaperTextureParams, RetinaTextureParams


@dataclass
class TextureLevel:
    """One resolution of the albedo: texel centres at (u0 + j*s, v0 - i*s).

    `albedo` is float32 in 0..1, or uint8 in 0..255 (the full-resolution level, to save memory).
    """
    albedo: np.ndarray      # (N, N, 3)
    texel_mm: float
    u0_mm: float            # u of column 0
    v0_mm: float            # v of row 0

    @property
    def uv_from_tex(self) -> np.ndarray:
        """3x3: homogeneous (column j, row i) -> (u, v)."""
        s = self.texel_mm
        return np.array([[s, 0.0, self.u0_mm], [0.0, -s, self.v0_mm], [0.0, 0.0, 1.0]])

    def tex_from_uv(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float)
        return np.stack([(uv[..., 0] - self.u0_mm) / self.texel_mm, (self.v0_mm - uv[..., 1]) / self.texel_mm], axis=-1)

    def draw_disc(self, uv_mm: np.ndarray, r0_mm: float, edge_mm: float, color_bgr,
                  stretch: float = 1.0, angle_rad: float = 0.0) -> None:
        """A soft disc; with `stretch` != 1 an ellipse, `stretch` times longer along `angle_rad`."""
        s = self.texel_mm
        m = r0_mm * max(1.0, stretch) + 4.0 * max(edge_mm, s)
        jc, ic = self.tex_from_uv(np.asarray(uv_mm, float))
        n = self.albedo.shape[0]
        j0, j1 = max(0, int(math.floor(jc - m / s))), min(n, int(math.ceil(jc + m / s)) + 1)
        i0, i1 = max(0, int(math.floor(ic - m / s))), min(n, int(math.ceil(ic + m / s)) + 1)
        if j0 >= j1 or i0 >= i1:
            return
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        du, dv = (jj - jc) * s, (ii - ic) * s
        if stretch != 1.0:
            c, sn = math.cos(angle_rad), math.sin(angle_rad)
            du, dv = (du * c + dv * sn) / stretch, -du * sn + dv * c
        r = np.hypot(du, dv)
        # soft edge; on a coarse level it is at least one texel wide so the disc does not alias
        w = math.hypot(edge_mm, 0.5 * s)
        p = (0.5 * (1.0 - np.tanh((r - r0_mm) / w))).astype(np.float32)[..., None]
        # a slightly darker core, as a charred spot has (assumption)
        core = (0.85 + 0.3 * np.clip(r / r0_mm, 0.0, 1.0) ** 2).astype(np.float32)[..., None]
        scale = np.float32(255.0 if self.albedo.dtype == np.uint8 else 1.0)
        roi = self.albedo[i0:i1, j0:j1].astype(np.float32) / scale
        dark = np.minimum(roi, np.asarray(color_bgr, np.float32) * core)
        out = (roi * (1.0 - p) + dark * p) * scale
        self.albedo[i0:i1, j0:j1] = np.round(out) if self.albedo.dtype == np.uint8 else out


@dataclass
class SurfaceTexture:
    """The surface's albedo at full resolution (post-op scans) and at half (camera rendering).

    The cameras sample the surface at ~12 um, so rendering from the 2x2-averaged level (10 um) is
    both faster and free of the aliasing a 5 um texture would show.
    """
    levels: list[TextureLevel]

    @property
    def full(self) -> TextureLevel:
        return self.levels[0]

    @property
    def render_level(self) -> TextureLevel:
        return self.levels[-1]

    @property
    def albedo(self) -> np.ndarray:
        return self.levels[0].albedo

    @property
    def texel_mm(self) -> float:
        return self.levels[0].texel_mm

    def copy(self) -> "SurfaceTexture":
        return SurfaceTexture([TextureLevel(l.albedo.copy(), l.texel_mm, l.u0_mm, l.v0_mm) for l in self.levels])

    def draw_burn(self, uv_mm: np.ndarray, diameter_mm: float, edge_mm: float, burn_bgr,
                  stretch: float = 1.0, angle_rad: float = 0.0) -> None:
        """Darken a soft-edged disc or ellipse (the coagulated spot) centred at surface (u, v), on every level."""
        for lvl in self.levels:
            lvl.draw_disc(uv_mm, 0.5 * diameter_mm, edge_mm, burn_bgr, stretch, angle_rad)


def _smooth_noise(g: np.random.Generator, n: int, cells: int, blur_px: float = 0.0) -> np.ndarray:
    """Zero-mean, unit-std noise with features about n/cells texels across."""
    small = g.standard_normal((cells, cells)).astype(np.float32)
    big = cv2.resize(small, (n, n), interpolation=cv2.INTER_CUBIC)
    if blur_px > 0:
        big = cv2.GaussianBlur(big, (0, 0), blur_px)
    big -= big.mean()
    return big / (big.std() + 1e-12)


def _walk(g: np.random.Generator, start: np.ndarray, heading: float, length_px: float, step_px: float,
          turn_sigma: float) -> np.ndarray:
    n = max(2, int(length_px / step_px) + 1)
    hd = heading + np.cumsum(np.concatenate([[0.0], g.normal(0.0, turn_sigma, n - 1)]))
    steps = np.stack([np.cos(hd), np.sin(hd)], axis=1) * step_px
    return start + np.vstack([np.zeros((1, 2)), np.cumsum(steps[:-1], axis=0)])


_SHIFT = 3  # sub-texel precision of the drawn curves


def paper_albedo(p: PaperTextureParams, n: int, texel_mm: float, seed: int) -> np.ndarray:
    g = streams.rng(seed, "texture_paper")
    mottle = _smooth_noise(g, n, max(4, int(n * texel_mm / 0.25)))      # ~0.25 mm clouds
    grain = _smooth_noise(g, n, max(4, int(n * texel_mm / 0.03)), 1.0)  # ~30 um grain
    # fibres: gently curving random walks (all drawn at once, grouped by canvas, width and shade)
    k, pts_per = p.fibre_count, 8
    length = g.uniform(*p.fibre_length_mm, k) / texel_mm
    width = np.maximum(1, np.round(g.uniform(*p.fibre_width_um, k) * 1e-3 / texel_mm)).astype(int)
    heading = g.uniform(0, 2 * math.pi, k)[:, None] + np.cumsum(g.normal(0.0, 0.15, (k, pts_per)), axis=1)
    step = (length / (pts_per - 1))[:, None, None]
    steps = np.stack([np.cos(heading), np.sin(heading)], axis=2) * step
    pts = g.uniform(0, n, (k, 1, 2)) + np.cumsum(steps, axis=1) - steps[:, :1]
    pts = np.round(pts * (1 << _SHIFT)).astype(np.int32)
    bright_sel = g.random(k) < 0.6
    shade = np.minimum(3, (g.random(k) * 4).astype(int))
    canvases = {True: np.zeros((n, n), np.uint8), False: np.zeros((n, n), np.uint8)}
    for b in (True, False):
        for w in np.unique(width):
            for sh in range(4):
                sel = np.nonzero((bright_sel == b) & (width == w) & (shade == sh))[0]
                if sel.size:
                    cv2.polylines(canvases[b], list(pts[sel]), False, 90 + 55 * sh, int(w), cv2.LINE_AA, _SHIFT)
    fib = cv2.subtract(canvases[True], canvases[False], dtype=cv2.CV_32F) * np.float32(1.0 / 255.0)
    fib = cv2.GaussianBlur(fib, (0, 0), 1.0)
    mod = 1.0 + p.mottle_contrast * mottle + p.grain_contrast * grain + p.fibre_contrast * fib
    alb = cv2.merge([mod * np.float32(c) for c in p.base_bgr])
    return np.clip(alb, 0.0, 1.0, out=alb)


def retina_albedo(p: RetinaTextureParams, n: int, texel_mm: float, seed: int) -> np.ndarray:
    g = streams.rng(seed, "texture_retina")
    mottle = _smooth_noise(g, n, max(4, int(n * texel_mm / 0.4)))
    grain = _smooth_noise(g, n, max(4, int(n * texel_mm / 0.05)), 1.0)
    vessel = np.zeros((n, n), np.uint8)
    step_px = 0.04 / texel_mm
    margin = 0.2 * n
    for t in range(p.vessel_trees):
        mask = np.zeros((n, n), np.uint8)
        side = (t + int(g.integers(4))) % 4
        a = g.uniform(0.1 * n, 0.9 * n)
        start = [np.array([a, 0.0]), np.array([n - 1.0, a]), np.array([a, n - 1.0]), np.array([0.0, a])][side]
        inward = [math.pi / 2, math.pi, -math.pi / 2, 0.0][side] + g.uniform(-0.6, 0.6)
        stack = [(start, inward, g.uniform(*p.vessel_root_width_um) * 1e-3)]
        segments = 0
        # arteries lighter, veins darker (assumption): one shade per tree
        shade = int(255 * g.uniform(0.75, 1.0))
        while stack and segments < 80:
            pt, hd, w_mm = stack.pop()
            segments += 1
            pts = _walk(g, pt, hd, g.uniform(*p.vessel_branch_mm) / texel_mm, step_px, 0.05)
            cv2.polylines(mask, [np.round(pts * (1 << _SHIFT)).astype(np.int32)], False, shade,
                          max(1, int(round(w_mm / texel_mm))), cv2.LINE_AA, _SHIFT)
            end = pts[-1]
            if not (-margin < end[0] < n + margin and -margin < end[1] < n + margin):
                continue
            d = pts[-1] - pts[-2]
            end_hd = math.atan2(d[1], d[0])
            # a fork: the vessel goes on a little thinner, and a thinner side branch leaves it at a
            # wider angle (often, not always), so a few large vessels carry sparse small ones
            side = 1.0 if g.random() < 0.5 else -1.0
            stack.append((end, end_hd - side * math.radians(g.uniform(5, 20)), w_mm * g.uniform(0.8, 0.92)))
            if g.random() < 0.7:
                stack.append((end, end_hd + side * math.radians(g.uniform(35, 70)), w_mm * g.uniform(0.45, 0.7)))
            stack = [b for b in stack if b[2] * 1e3 >= p.vessel_min_width_um]
        cv2.max(vessel, mask, dst=vessel)
    v = cv2.GaussianBlur(vessel.astype(np.float32) * np.float32(1.0 / 255.0), (0, 0), 1.0)
    # pigment variation is mostly in the red/green balance (assumption)
    chan_w = (0.6, 1.2, 0.8)
    planes = []
    for c in range(3):
        bg = np.float32(p.base_bgr[c]) * (1.0 + p.mottle_contrast * chan_w[c] * mottle + p.grain_contrast * grain)
        vc = np.float32(p.vessel_bgr[c]) * (1.0 + 0.5 * p.grain_contrast * grain)
        planes.append(bg * (1.0 - v) + vc * v)
    alb = cv2.merge(planes)
    return np.clip(alb, 0.0, 1.0, out=alb)


@functools.lru_cache(maxsize=4)
def _base_texture(kind: str, params, extent_mm: float, texel_um: float, seed: int) -> SurfaceTexture:
    s = texel_um * 1e-3
    n = 2 * int(round(extent_mm / s / 2))
    alb = paper_albedo(params, n, s, seed) if kind == "paper" else retina_albedo(params, n, s, seed)
    half = 0.5 * (n - 1) * s
    full = TextureLevel(cv2.convertScaleAbs(alb, alpha=255.0), s, -half, half)
    # 2x2 block means: a level-1 texel centre sits half a level-0 texel in from its block's corner
    low = TextureLevel(cv2.resize(alb, (n // 2, n // 2), interpolation=cv2.INTER_AREA), 2 * s, -half + 0.5 * s, half - 0.5 * s)
    for lvl in (full, low):
        lvl.albedo.setflags(write=False)
    return SurfaceTexture([full, low])


def make_texture(kind: str, params, extent_mm: float, texel_um: float, seed: int) -> SurfaceTexture:
    """A fresh (writable) texture; generation is cached per (kind, params, seed)."""
    return _base_texture(kind, params, extent_mm, texel_um, seed).copy()
