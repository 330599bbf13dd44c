"""Target patterns in 2D surface millimetres and their placement on the reconstructed plane.

Surface coordinates (docs/conventions.md): `(u, v)` millimetres on the plane, origin at the pattern
centre. A plane is given by a point, a normal and an in-plane axis `u`; `v = n × u`, so that
`(u, v, n)` is right-handed. The normal is turned to point up (`+z`, toward the microscope) so a
pattern is never mirrored in the microscope's view, whichever sign the caller's normal had.

The paper's pattern (section III): targets 600 µm apart along circles of 1, 2 and 3 mm diameter,
32 in all. Rounding each ring on its own, `n_i = round(π·d_i / 0.6)`, gives 5 + 10 + 16 = 31, so the
rule here apportions a requested total over the rings:

    start from n_i = round(π·d_i / s); while the sum is short (long) of the total, add one target to
    (remove one from) the ring where the change leaves that ring's spacing π·d_i / n_i closest to s.

For the paper this adds the 32nd target to the 2 mm ring: 5, 11, 16 targets, spaced 628, 571 and
589 µm along the arcs (within 5 % of 600 µm; straight-line chords 588, 564 and 585 µm). The
alternatives are worse: a sixth target on the 1 mm ring spaces it 524 µm (-13 %), and a centre
target would burn the foveal centre, which treatment avoids (FIGURES.md: burns no closer than
500 µm to the fovea; the 1 mm ring sits exactly at that limit).

Staggering: the innermost ring starts on `+u`; each outer ring is turned by the angle (searched in
3600 steps over one of its own angular steps) that maximises the smallest angular gap between its
targets and those of the ring inside it, so no two targets of adjacent rings lie on the same radius.
The angle differences of two rings fall on a lattice of 360°/lcm(n_i, n_j), so the best gap is half
of that: 3.3° between the paper's 5- and 11-target rings, 1.0° between the 11 and 16 (17–26 µm
sideways at those radii; without staggering all three rings start on +u).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from orchestrator.errors import PatternError, PatternFileError, PlanError
from protocol.pattern import PAPER_RING_DIAMETERS_MM, PAPER_SPACING_MM, PAPER_TARGET_COUNT

# The manipulator's workspace is a cylinder 4 mm in diameter (paper, section II.A): a target farther
# than its radius from the pattern centre cannot be reached without the hand moving.
REACH_RADIUS_MM = 2.0
_STAGGER_STEPS = 3600  # candidate turns within one angular step of a ring


@dataclass(frozen=True, eq=False)
class Pattern:
    """A planned set of targets.

    `targets_uv_mm` is (N, 2), read-only. `ring_diameters_mm` lists the circles the pattern is built
    on (drawn on annotated images); `ring_of_target[i]` is the index of target i's ring, or -1.
    """

    targets_uv_mm: np.ndarray
    name: str = "custom"
    ring_diameters_mm: tuple[float, ...] = ()
    ring_of_target: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        arr = _as_uv_array(self.targets_uv_mm, what=f"pattern {self.name!r}")
        arr.setflags(write=False)
        object.__setattr__(self, "targets_uv_mm", arr)
        if self.ring_of_target and len(self.ring_of_target) != len(arr):
            raise PatternError(
                f"pattern {self.name!r}: ring_of_target has {len(self.ring_of_target)} entries "
                f"for {len(arr)} targets"
            )

    def __len__(self) -> int:
        return len(self.targets_uv_mm)


@dataclass(frozen=True, eq=False)
class AvoidanceZone:
    """A disk on the surface that no target may fall in (e.g. around the fovea)."""

    center_uv_mm: tuple[float, float]
    radius_mm: float
    name: str = "zone"

    def __post_init__(self) -> None:
        c = np.asarray(self.center_uv_mm, dtype=float).reshape(-1)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise PatternError(f"avoidance zone {self.name!r}: center_uv_mm must be 2 finite numbers")
        if not (math.isfinite(self.radius_mm) and self.radius_mm > 0):
            raise PatternError(f"avoidance zone {self.name!r}: radius_mm must be > 0, got {self.radius_mm}")
        object.__setattr__(self, "center_uv_mm", (float(c[0]), float(c[1])))


def _as_uv_array(values: object, what: str) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PatternError(f"{what}: targets must be numbers, shape (N, 2): {exc}") from None
    if arr.size == 0:
        raise PatternError(f"{what}: no targets")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise PatternError(f"{what}: targets must have shape (N, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise PatternError(f"{what}: target {bad} is not finite: {arr[bad].tolist()}")
    return arr


# --- ring patterns -------------------------------------------------------------------------------


def ring_counts(
    diameters_mm: Sequence[float], spacing_mm: float = PAPER_SPACING_MM, total: int | None = None
) -> tuple[int, ...]:
    """Targets per ring: rounded circumference / spacing, then apportioned to `total` (module doc)."""
    if spacing_mm <= 0:
        raise PatternError(f"spacing_mm must be > 0, got {spacing_mm}")
    if not diameters_mm or any(not (d > 0) for d in diameters_mm):
        raise PatternError(f"ring diameters must be > 0, got {list(diameters_mm)}")
    circ = [math.pi * d for d in diameters_mm]
    counts = [max(1, round(c / spacing_mm)) for c in circ]
    if total is None:
        return tuple(counts)
    if total < len(counts):
        raise PatternError(f"total {total} is fewer than one target per ring ({len(counts)} rings)")

    def deviation(i: int, n: int) -> float:
        return abs(circ[i] / n / spacing_mm - 1.0)

    while sum(counts) != total:
        step = 1 if sum(counts) < total else -1
        candidates = [i for i in range(len(counts)) if counts[i] + step >= 1]
        best = min(candidates, key=lambda i: (deviation(i, counts[i] + step), i))
        counts[best] += step
    return tuple(counts)


def _angular_gap(a: np.ndarray, b: np.ndarray) -> float:
    d = np.abs((a[:, None] - b[None, :] + math.pi) % (2 * math.pi) - math.pi)
    return float(d.min())


def rings(
    diameters_mm: Sequence[float] = PAPER_RING_DIAMETERS_MM,
    spacing_mm: float = PAPER_SPACING_MM,
    total: int | None = None,
    stagger: bool = True,
    name: str = "rings",
) -> Pattern:
    """Targets evenly spaced on concentric circles, counts from `ring_counts`, staggered if asked."""
    counts = ring_counts(diameters_mm, spacing_mm, total)
    points: list[np.ndarray] = []
    ring_of: list[int] = []
    inner_angles: np.ndarray | None = None
    for i, (d, n) in enumerate(zip(diameters_mm, counts)):
        step = 2 * math.pi / n
        base = np.arange(n) * step
        phase = 0.0
        if stagger and inner_angles is not None:
            # Search one step of this ring: a turn by a whole step gives the same set of angles.
            candidates = np.arange(_STAGGER_STEPS) * (step / _STAGGER_STEPS)
            gaps = [_angular_gap(base + c, inner_angles) for c in candidates]
            phase = float(candidates[int(np.argmax(gaps))])
        angles = base + phase
        r = d / 2.0
        points.append(np.column_stack([r * np.cos(angles), r * np.sin(angles)]))
        ring_of.extend([i] * n)
        inner_angles = angles
    return Pattern(
        np.vstack(points),
        name=name,
        ring_diameters_mm=tuple(float(d) for d in diameters_mm),
        ring_of_target=tuple(ring_of),
    )


def paper_pattern(stagger: bool = True) -> Pattern:
    """The paper's 32 targets on 1, 2 and 3 mm circles, 600 µm apart (5, 11, 16 per ring)."""
    return rings(PAPER_RING_DIAMETERS_MM, PAPER_SPACING_MM, PAPER_TARGET_COUNT, stagger, name="paper")


def grid(n_x: int, n_y: int, pitch_mm: float) -> Pattern:
    """An n_x × n_y square grid centred on the origin, row by row (u fastest)."""
    if int(n_x) != n_x or int(n_y) != n_y or n_x < 1 or n_y < 1:
        raise PatternError(f"grid needs n_x, n_y >= 1 (integers), got {n_x}, {n_y}")
    if not (pitch_mm > 0 and math.isfinite(pitch_mm)):
        raise PatternError(f"grid pitch_mm must be > 0, got {pitch_mm}")
    u = (np.arange(n_x) - (n_x - 1) / 2.0) * pitch_mm
    v = (np.arange(n_y) - (n_y - 1) / 2.0) * pitch_mm
    uu, vv = np.meshgrid(u, v)
    return Pattern(np.column_stack([uu.ravel(), vv.ravel()]), name=f"grid{n_x}x{n_y}")


# --- files ---------------------------------------------------------------------------------------


def load_targets(path: str | Path) -> Pattern:
    """Targets from a file: JSON `{"targets_mm": [[u, v], ...]}` or `[[u, v], ...]`, or CSV with a
    header holding the columns `u_mm,v_mm` (other columns are ignored). Raises `PatternFileError`."""
    p = Path(path)
    if not p.is_file():
        raise PatternFileError(f"target file {p}: not found")
    suffix = p.suffix.lower()
    if suffix == ".json":
        rows = _load_json(p)
    elif suffix == ".csv":
        rows = _load_csv(p)
    else:
        raise PatternFileError(f"target file {p}: unknown extension {p.suffix!r}; use .json or .csv")
    try:
        return Pattern(rows, name=p.stem)
    except PatternError as exc:
        raise PatternFileError(f"target file {p}: {exc}") from None


def _load_json(p: Path) -> list[list[float]]:
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise PatternFileError(f"target file {p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except UnicodeDecodeError as exc:
        raise PatternFileError(f"target file {p}: not UTF-8 text: {exc}") from None
    if isinstance(doc, dict):
        if "targets_mm" not in doc:
            raise PatternFileError(
                f"target file {p}: JSON object lacks the key 'targets_mm' (keys: {sorted(doc)})"
            )
        doc = doc["targets_mm"]
    if not isinstance(doc, list):
        raise PatternFileError(f"target file {p}: expected a list of [u, v] pairs, got {type(doc).__name__}")
    rows = []
    for i, item in enumerate(doc):
        ok = (
            isinstance(item, list)
            and len(item) == 2
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in item)
        )
        if not ok:
            raise PatternFileError(f"target file {p}: target {i} must be [u_mm, v_mm] numbers, got {item!r}")
        rows.append([float(item[0]), float(item[1])])
    return rows


def _load_csv(p: Path) -> list[list[float]]:
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PatternFileError(f"target file {p}: not UTF-8 text: {exc}") from None
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    if "u_mm" not in header or "v_mm" not in header:
        raise PatternFileError(f"target file {p}: CSV header must contain u_mm,v_mm; found {header}")
    reader.fieldnames = header
    rows = []
    for row in reader:
        line = reader.line_num
        try:
            rows.append([float(row["u_mm"]), float(row["v_mm"])])
        except (TypeError, ValueError):
            raise PatternFileError(
                f"target file {p}: line {line}: u_mm, v_mm must be numbers, got {row['u_mm']!r}, {row['v_mm']!r}"
            ) from None
    return rows


# --- planning ------------------------------------------------------------------------------------


def plan(
    pattern: Pattern | np.ndarray | Sequence[Sequence[float]],
    zones: Iterable[AvoidanceZone] = (),
    *,
    max_radius_mm: float | None = REACH_RADIUS_MM,
    min_separation_mm: float | None = None,
) -> Pattern:
    """Check a pattern before treatment and return it (as a `Pattern`); raise `PlanError` if any
    target lies inside an avoidance zone (its edge is allowed), beyond `max_radius_mm` from the centre,
    or closer than `min_separation_mm` to another target. The first offence is named."""
    pat = pattern if isinstance(pattern, Pattern) else Pattern(np.asarray(pattern, dtype=float))
    uv = pat.targets_uv_mm
    for zone in zones:
        dist = np.linalg.norm(uv - np.asarray(zone.center_uv_mm), axis=1)
        # "No closer than r" allows exactly r (the paper's 1 mm ring sits 500 µm from its centre,
        # the fovea's limit); the nanometre slack absorbs rounding of targets placed on the edge.
        inside = np.flatnonzero(dist < zone.radius_mm - 1e-6)
        if inside.size:
            i = int(inside[0])
            raise PlanError(
                f"target {i} at (u, v) = ({uv[i, 0]:.3f}, {uv[i, 1]:.3f}) mm lies inside avoidance zone "
                f"{zone.name!r} (centre ({zone.center_uv_mm[0]:.3f}, {zone.center_uv_mm[1]:.3f}) mm, "
                f"radius {zone.radius_mm:.3f} mm; {dist[i]:.3f} mm from its centre); "
                f"{inside.size} target(s) in that zone: move the pattern or the zone"
            )
    if max_radius_mm is not None:
        r = np.linalg.norm(uv, axis=1)
        far = np.flatnonzero(r > max_radius_mm)
        if far.size:
            i = int(far[0])
            raise PlanError(
                f"target {i} at (u, v) = ({uv[i, 0]:.3f}, {uv[i, 1]:.3f}) mm is {r[i]:.3f} mm from the "
                f"pattern centre, beyond the reach of {max_radius_mm:.3f} mm; shrink the pattern"
            )
    if min_separation_mm is not None and len(uv) > 1:
        d = np.linalg.norm(uv[:, None, :] - uv[None, :, :], axis=2)
        np.fill_diagonal(d, np.inf)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[i, j] < min_separation_mm:
            a, b = sorted((int(i), int(j)))
            raise PlanError(
                f"targets {a} and {b} are {d[i, j] * 1000:.0f} µm apart, closer than the minimum "
                f"{min_separation_mm * 1000:.0f} µm"
            )
    return pat


# --- placement on a plane ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlaneFrame:
    """An orthonormal frame on a plane: `origin_mm` (the pattern centre), in-plane `axis_u`,
    `axis_v` and `normal` (up), all (3,) ASAP."""

    origin_mm: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    normal: np.ndarray

    def to_mm(self, uv_mm: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_mm, dtype=float).reshape(-1, 2)
        return self.origin_mm + uv[:, :1] * self.axis_u + uv[:, 1:] * self.axis_v

    def to_uv(self, points_mm: np.ndarray) -> np.ndarray:
        rel = np.asarray(points_mm, dtype=float).reshape(-1, 3) - self.origin_mm
        return np.column_stack([rel @ self.axis_u, rel @ self.axis_v])

    def height_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Signed distance of points above the plane (along the normal)."""
        return (np.asarray(points_mm, dtype=float).reshape(-1, 3) - self.origin_mm) @ self.normal


def _vec3(x: object, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise PatternError(f"{what} must be 3 finite numbers, got {np.asarray(x).tolist()}")
    return a


def plane_frame(
    plane_point_mm: Sequence[float],
    plane_normal: Sequence[float],
    axis_u: Sequence[float],
    center_offset_mm: Sequence[float] = (0.0, 0.0),
) -> PlaneFrame:
    """The frame of the plane through `plane_point_mm` with normal `plane_normal`; `axis_u` is made
    in-plane and unit (Gram–Schmidt); the origin is the plane point moved by `center_offset_mm`
    (u, v) in the plane, i.e. the pattern centre."""
    p0 = _vec3(plane_point_mm, "plane_point_mm")
    n = _vec3(plane_normal, "plane_normal")
    u = _vec3(axis_u, "axis_u")
    n_len = np.linalg.norm(n)
    if n_len < 1e-12:
        raise PatternError("plane_normal has zero length")
    n = n / n_len
    if n[2] < 0:  # point up, toward the microscope, so (u, v) is not mirrored in its view
        n = -n
    u = u - (u @ n) * n
    u_len = np.linalg.norm(u)
    if u_len < 1e-9:
        raise PatternError("axis_u is parallel to the plane normal; give an in-plane direction")
    u = u / u_len
    v = np.cross(n, u)
    off = np.asarray(center_offset_mm, dtype=float).reshape(-1)
    if off.shape != (2,) or not np.all(np.isfinite(off)):
        raise PatternError(f"center_offset_mm must be (u, v) mm, got {np.asarray(center_offset_mm).tolist()}")
    origin = p0 + off[0] * u + off[1] * v
    return PlaneFrame(origin, u, v, n)


def place_on_plane(
    targets_uv_mm: np.ndarray | Sequence[Sequence[float]],
    plane_point_mm: Sequence[float],
    plane_normal: Sequence[float],
    axis_u: Sequence[float],
    center_offset_mm: Sequence[float] = (0.0, 0.0),
) -> np.ndarray:
    """(N, 2) surface (u, v) mm -> (N, 3) ASAP mm on the plane (see `plane_frame`)."""
    uv = _as_uv_array(targets_uv_mm, what="place_on_plane")
    return plane_frame(plane_point_mm, plane_normal, axis_u, center_offset_mm).to_mm(uv)


def to_surface_uv(
    points_mm: np.ndarray | Sequence[Sequence[float]],
    plane_point_mm: Sequence[float],
    plane_normal: Sequence[float],
    axis_u: Sequence[float],
    center_offset_mm: Sequence[float] = (0.0, 0.0),
) -> np.ndarray:
    """(N, 3) ASAP mm -> (N, 2) surface (u, v) mm: the inverse of `place_on_plane` (points off the
    plane are projected onto it along the normal)."""
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    return plane_frame(plane_point_mm, plane_normal, axis_u, center_offset_mm).to_uv(pts)
