"""`micron bench estimate --sim KEY=VALUE`: a world parameter varied for a bench row, strictly checked."""
from __future__ import annotations

import pytest

from hardware_sim.envs.rig import make_world
from orchestrator.bench.estimation import parse_sim_overrides, row_text


def test_overrides_nest_by_their_dotted_keys_and_read_values_as_yaml():
    got = parse_sim_overrides(["realism.asap_field_error.amplitude_um=5", "realism.asap_field_error.enabled=false",
                               "realism.cockle.wavelength_mm=[3, 9]"])
    assert got == {"realism": {"asap_field_error": {"amplitude_um": 5, "enabled": False},
                               "cockle": {"wavelength_mm": [3, 9]}}}
    assert parse_sim_overrides([]) == {}


@pytest.mark.parametrize("bad", ["realism.cockle", "=3", "realism..x=1"])
def test_a_malformed_override_is_refused_with_its_text(bad):
    with pytest.raises(ValueError, match="--sim"):
        parse_sim_overrides([bad])


def test_an_override_reaches_the_world_and_an_unknown_key_is_refused():
    w = make_world("clamped", 1, "realistic", parse_sim_overrides(["realism.asap_field_error.amplitude_um=5"]))
    assert w.params.realism.asap_field_error.amplitude_um == 5.0
    assert make_world("clamped", 1, "realistic").params.realism.asap_field_error.amplitude_um != 5.0
    with pytest.raises(ValueError, match="unknown key"):
        make_world("clamped", 1, "realistic", parse_sim_overrides(["realism.asap_field_error.amplitud_um=5"]))


def test_the_row_names_its_overrides():
    row = {"fidelity": "realistic", "sim": {"realism": {"asap_field_error": {"amplitude_um": 5}}}, "seed": 1,
           "offset_err_um": 1.0, "beam_axis_err_deg": 0.0, "plane_tilt_err_deg": 0.0, "height_mean_um": 0.0,
           "tip_um": {"mean": 1.0}, "geo_um": {"mean": 1.0}, "vision_um": {"mean": 1.0, "max": 2.0},
           "cal_inliers": "1/1", "reprojection_px": {}, "cpu_s": 1.0}
    assert row_text(row).startswith("realistic realism.asap_field_error.amplitude_um=5 ")
