"""Simulator parameters: frozen dataclasses built from a scenario YAML's `sim:` section.

A scenario file (configs/scenarios/NAME.yaml) has the top-level keys `name`, `description`, `sim`
and optionally `extends` (another scenario file of the same folder, deep-merged underneath: the one
source of truth for shared defaults is base.yaml). Other top-level sections (`controller:`,
`vision:`, `session:` ...) belong to other parts of the project and are ignored here. Inside `sim:`
every key is required and unknown keys are errors, so a typo cannot silently fall back to a default:
the dataclasses carry no defaults, the YAML does.
"""
from __future__ import annotations

import copy
import dataclasses
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .fidelity import EFFECTS, FIDELITIES, parse_fidelity  # noqa: F401 (re-exported)

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "configs" / "scenarios"

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class TimeParams:
    tick_ns: int
    camera_rate_hz: float
    exposure_s: float


@dataclass(frozen=True)
class ToolParams:
    l0_mm: float
    theta_x_deg: float
    theta_y_deg: float
    jitter_theta_deg: float
    jitter_l0_mm: float
    nominal_l0_mm: float
    shaft_diameter_mm: float


@dataclass(frozen=True)
class RigParams:
    tool_tilt_deg: float
    tool_azimuth_deg: float
    neutral_standoff_mm: float
    aim_point_xy_mm: Vec2
    handle_back_mm: float
    rcm_height_above_surface_mm: float


@dataclass(frozen=True)
class ManipulatorParams:
    bandwidth_hz: float
    damping_ratio: float
    workspace_length_mm: float
    workspace_diameter_mm: float
    locked: bool


@dataclass(frozen=True)
class TremorParams:
    enabled: bool
    rms_um: Vec3
    band_hz: Vec2
    filter_order: int
    rot_rms_mrad: Vec3


@dataclass(frozen=True)
class DriftParams:
    enabled: bool
    rms_um: Vec3
    cutoff_hz: float
    bound_um: Vec3


@dataclass(frozen=True)
class HandParams:
    tremor: TremorParams
    drift: DriftParams


@dataclass(frozen=True)
class OperatorParams:
    enabled: bool
    reaction_s: float
    reaction_jitter_s: float
    reach_base_s: float
    reach_per_bit_s: float
    reach_width_mm: float
    endpoint_sigma_um: float
    endpoint_sigma_frac: float
    correction_threshold_um: float


@dataclass(frozen=True)
class AsapParams:
    pos_noise_rms_um: float
    rot_noise_rms_mrad: float


@dataclass(frozen=True)
class EyeMotionParams:
    enabled: bool
    drift_amp_deg: Vec3
    drift_period_range_s: Vec2
    saccade_interval_range_s: Vec2
    saccade_amp_range_deg: Vec2
    saccade_duration_s: float
    saccade_bound_deg: float


@dataclass(frozen=True)
class EyeParams:
    kind: str
    texture: str
    origin_mm: Vec3
    tilt_deg: float
    tilt_axis_azimuth_deg: float
    sphere_radius_mm: float
    motion: EyeMotionParams


@dataclass(frozen=True)
class CameraParams:
    focal_px: float
    principal_px: Vec2
    centre_offset_mm: Vec3
    rot_deg: Vec3


@dataclass(frozen=True)
class CamerasParams:
    width_px: int
    height_px: int
    working_distance_mm: float
    stereo_base_mm: float
    look_at_mm: Vec3
    left: CameraParams
    right: CameraParams


@dataclass(frozen=True)
class PaperTextureParams:
    base_bgr: Vec3
    mottle_contrast: float
    fibre_count: int
    fibre_length_mm: Vec2
    fibre_width_um: Vec2
    fibre_contrast: float
    grain_contrast: float
    burn_bgr: Vec3


@dataclass(frozen=True)
class RetinaTextureParams:
    base_bgr: Vec3
    mottle_contrast: float
    grain_contrast: float
    vessel_bgr: Vec3
    vessel_trees: int
    vessel_root_width_um: Vec2
    vessel_min_width_um: float
    vessel_branch_mm: Vec2
    burn_bgr: Vec3


@dataclass(frozen=True)
class BeamRenderParams:
    sigma_um: float
    peak: float
    color_bgr: Vec3


@dataclass(frozen=True)
class ShaftRenderParams:
    color_bgr: Vec3
    highlight_bgr: Vec3


@dataclass(frozen=True)
class SaturationRenderParams:
    tint_bgr: Vec3
    scene_weight: float


@dataclass(frozen=True)
class RenderParams:
    texel_um: float
    texture_extent_mm: float
    exposure_gain: float
    vignetting: float
    noise_sigma_dn: float
    burn_edge_um: float
    beam: BeamRenderParams
    shaft: ShaftRenderParams
    saturation: SaturationRenderParams
    paper: PaperTextureParams
    retina: RetinaTextureParams


@dataclass(frozen=True)
class LaserParams:
    pulse_s: float
    spot_diameter_um: float


# ------------------------------------------------------------------------ the hidden rig (realism)
# What a real rig would not tell the software. Read only here and in the models of hardware_sim;
# tests/foundation/test_fidelity_isolation.py proves no service or orchestrator file names them.


@dataclass(frozen=True)
class BentFibreParams:
    enabled: bool
    arc_ratio: float


@dataclass(frozen=True)
class AsapFieldErrorParams:
    enabled: bool
    amplitude_um: float
    wavelength_mm: float


@dataclass(frozen=True)
class AsapColouredNoiseParams:
    enabled: bool
    corr_time_s: float


@dataclass(frozen=True)
class AsapLatencyParams:
    enabled: bool
    latency_ms: float


@dataclass(frozen=True)
class StewartParams:
    enabled: bool
    base_radius_mm: float
    platform_radius_mm: float
    base_spread_deg: float
    platform_spread_deg: float
    joint_height_mm: float
    stroke_mm: float
    max_speed_mm_s: float
    max_accel_mm_s2: float
    loop_bandwidth_hz: float
    deadband_um: float
    breakaway_speed_mm_s: float


@dataclass(frozen=True)
class DistortionParams:
    enabled: bool
    corner_shift_px: Vec2          # (left, right) radial shift at the image corner, barrel < 0
    tangential_px: Vec2            # (left, right) decentring shift at the corner


@dataclass(frozen=True)
class DefocusParams:
    enabled: bool
    blur_px_per_mm: float
    depth_of_field_mm: float


@dataclass(frozen=True)
class MotionBlurParams:
    enabled: bool
    samples: int


@dataclass(frozen=True)
class FrameTimingParams:
    enabled: bool
    content_lag_ms: float
    drop_probability: float
    late_probability: float
    late_max_ms: float


@dataclass(frozen=True)
class CockleParams:
    enabled: bool
    amplitude_um: float
    wavelength_mm: Vec2


@dataclass(frozen=True)
class LaserRealismParams:
    enabled: bool
    treatment_offset_um: float
    trigger_latency_ms: float
    spot_size_cv: float
    spot_ellipticity: float


@dataclass(frozen=True)
class LooksParams:
    enabled: bool
    glare_gain: float
    fibre_glow: float
    bevel_deg: float
    speckle_contrast: float
    halo_fraction: float
    halo_sigma_factor: float


@dataclass(frozen=True)
class BurnSmearParams:
    enabled: bool      # no parameter of its own: the smear is the beam's path during base.yaml's pulse


@dataclass(frozen=True)
class ToolFlexParams:
    enabled: bool
    flexural_rigidity_n_mm2: float
    linear_density_g_per_mm: float
    load_cutoff_hz: float


@dataclass(frozen=True)
class RealismParams:
    bent_fibre: BentFibreParams
    asap_field_error: AsapFieldErrorParams
    asap_coloured_noise: AsapColouredNoiseParams
    asap_latency: AsapLatencyParams
    stewart: StewartParams
    distortion: DistortionParams
    defocus: DefocusParams
    motion_blur: MotionBlurParams
    frame_timing: FrameTimingParams
    cockle: CockleParams
    laser: LaserRealismParams
    looks: LooksParams
    burn_smear: BurnSmearParams
    tool_flex: ToolFlexParams


if tuple(f.name for f in dataclasses.fields(RealismParams)) != EFFECTS:
    raise AssertionError("hardware_sim.fidelity.EFFECTS must list RealismParams' fields in order")


@dataclass(frozen=True)
class SimParams:
    time: TimeParams
    tool: ToolParams
    rig: RigParams
    manipulator: ManipulatorParams
    hand: HandParams
    operator: OperatorParams
    asap: AsapParams
    eye: EyeParams
    cameras: CamerasParams
    render: RenderParams
    laser: LaserParams
    realism: RealismParams


# ------------------------------------------------------------------------------------------ loading


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`, recursing into mappings (lists and scalars are replaced whole)."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def scenario_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return p
    return SCENARIO_DIR / f"{name_or_path}.yaml"


FIDELITY_DIR = SCENARIO_DIR / "fidelity"
def fidelity_overrides(spec: str) -> dict[str, Any]:
    """The `sim:` overlay of a fidelity spec: its profile's `realism:` plus the switches it turns off."""
    name, off = parse_fidelity(spec)
    doc = _load_doc(FIDELITY_DIR / f"{name}.yaml")
    sim = copy.deepcopy(doc.get("sim") or {})
    for effect in off:
        sim.setdefault("realism", {}).setdefault(effect, {})["enabled"] = False
    return sim


def load_scenario(name_or_path: str | Path, fidelity: str = "ideal") -> dict[str, Any]:
    """The whole scenario document, with its `extends` chain merged (all top-level keys kept) and the
    fidelity profile (configs/scenarios/fidelity/) merged over its `sim:` section. The library's
    default is `ideal` (the unit tests' world); sessions choose with `--fidelity` (CLI default
    realistic)."""
    doc = _load_doc(name_or_path)
    doc["sim"] = deep_merge(doc.get("sim") or {}, fidelity_overrides(fidelity))
    doc["fidelity"] = str(fidelity)
    return doc


def _load_doc(name_or_path: str | Path) -> dict[str, Any]:
    path = scenario_path(name_or_path)
    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f) or {}
    parent = doc.pop("extends", None)
    if parent:
        ppath = scenario_path(path.parent / (parent if str(parent).endswith((".yaml", ".yml")) else f"{parent}.yaml"))
        doc = deep_merge(_load_doc(ppath), doc)
    return doc


def _convert(tp: Any, value: Any, where: str) -> Any:
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: expected a mapping, got {value!r}")
        return build(tp, value, where)
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ValueError(f"{where}: expected {len(args)} numbers, got {value!r}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"{where}: unions are not supported")
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported type {tp!r}")


def build(cls: type, data: Mapping[str, Any], where: str = "sim") -> Any:
    """Build dataclass `cls` from `data`, strictly: every field required, no unknown key."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    return cls(**{n: _convert(hints[n], data[n], f"{where}.{n}") for n in names})


def sim_params(doc: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> SimParams:
    """`SimParams` from a scenario document (its `sim:` section), with optional `sim`-level overrides."""
    sim = doc.get("sim")
    if not isinstance(sim, Mapping):
        raise ValueError("scenario has no `sim:` section")
    if overrides:
        sim = deep_merge(sim, overrides)
    p = build(SimParams, sim)
    _validate(p)
    return p


def load_sim_params(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None,
                    fidelity: str = "ideal") -> SimParams:
    return sim_params(load_scenario(name_or_path, fidelity), overrides)


def _validate(p: SimParams) -> None:
    if p.eye.kind not in ("plane", "sphere"):
        raise ValueError(f"sim.eye.kind must be plane or sphere, got {p.eye.kind!r}")
    if p.eye.texture not in ("paper", "retina"):
        raise ValueError(f"sim.eye.texture must be paper or retina, got {p.eye.texture!r}")
    if p.time.tick_ns <= 0 or p.time.camera_rate_hz <= 0:
        raise ValueError("sim.time: tick and camera rate must be positive")
    lo, hi = p.hand.tremor.band_hz
    if not 0 < lo < hi:
        raise ValueError("sim.hand.tremor.band_hz must be increasing and positive")
