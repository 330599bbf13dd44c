"""Scenario files: loading, merging, strictness, and every parameter's cited source."""
from __future__ import annotations

import re

import pytest
import yaml

from hardware_sim import World, load_scenario, load_sim_params
from hardware_sim.params import SCENARIO_DIR, SimParams, build

SCENARIOS = ("clamped", "handheld", "manual", "phantom")


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios_load(name):
    doc = load_scenario(name)
    assert doc["name"] == name and doc["description"]
    p = load_sim_params(name)
    assert p.time.tick_ns == 1_000_000
    assert p.cameras.width_px == 800 and p.cameras.height_px == 600


def test_scenario_differences():
    c, h, m, ph = (load_sim_params(n) for n in SCENARIOS)
    assert not c.hand.tremor.enabled and not c.hand.drift.enabled
    assert h.hand.tremor.enabled and h.hand.drift.enabled
    # manual: the controller locks the servo for the treatment; the hardware is not locked
    assert not m.manipulator.locked and m.operator.enabled and m.hand.tremor.enabled
    assert ph.eye.kind == "sphere" and ph.eye.texture == "retina" and ph.eye.motion.enabled
    assert ph.eye.sphere_radius_mm == 12.5


def test_unknown_top_level_keys_ignored_and_sim_keys_strict(tmp_path):
    base = (SCENARIO_DIR / "base.yaml").as_posix()
    f = tmp_path / "x.yaml"
    f.write_text(f"extends: {base}\nname: x\ndescription: d\ncontroller: {{gain: 1}}\nvision: {{a: 2}}\nsim: {{}}\n")
    w = World.from_scenario(f, seed=0)
    assert w.scenario == "x"
    f.write_text(f"extends: {base}\nname: x\ndescription: d\nsim: {{laser: {{pulse_ms: 20}}}}\n")
    with pytest.raises(ValueError, match="unknown key"):
        load_sim_params(f)
    with pytest.raises(ValueError, match="missing key"):
        build(SimParams, {"time": {}})


def test_overrides_merge_into_sim():
    p = load_sim_params("clamped", overrides={"asap": {"pos_noise_rms_um": 2.0}})
    assert p.asap.pos_noise_rms_um == 2.0
    assert p.asap.rot_noise_rms_mrad == load_sim_params("clamped").asap.rot_noise_rms_mrad


@pytest.mark.parametrize("name", ("base",) + SCENARIOS)
def test_every_parameter_cites_a_source(name):
    """Each leaf value under `sim:` carries a comment naming its source (FIGURES/paper) or 'assumption'."""
    lines = (SCENARIO_DIR / f"{name}.yaml").read_text().splitlines()
    in_sim = False
    missing = []
    for ln in lines:
        if re.match(r"^sim:", ln):
            in_sim = True
            continue
        if in_sim and re.match(r"^\S", ln):
            in_sim = False
        m = re.match(r"^\s+([a-z_0-9]+):\s*([^#\s].*?)?\s*(#.*)?$", ln)
        if in_sim and m and m.group(2) and m.group(2) not in ("{}",):
            comment = m.group(3) or ""
            if not re.search(r"assumption|paper|FIGURES|conventions|switch|brief", comment, re.I):
                missing.append(ln.strip())
    assert not missing, missing


def test_yaml_is_valid_yaml():
    for f in SCENARIO_DIR.glob("*.yaml"):
        assert isinstance(yaml.safe_load(f.read_text()), dict)
