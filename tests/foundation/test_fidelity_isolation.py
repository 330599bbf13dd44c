"""The realistic rig's hidden parameters are read only by the simulator: no service or orchestrator file
names them (as test_truth_isolation.py proves for sim/truth)."""
from __future__ import annotations

import re

import yaml

from hardware_sim.params import EFFECTS, FIDELITY_DIR  # the test may read them; services may not
from tests.conftest import ROOT

# The benches (orchestrator/bench/: they build simulated frames and check against truth, never part of a
# running service's path)
# and scoring, which judges against the simulator's truth.
ALLOWED_PREFIXES = ("services/scoring/", "orchestrator/bench/")
ALLOWED_FILES: set[str] = set()
# Generic words a service may use for its own purposes (the effects' parameter names below are specific)
GENERIC = {"enabled", "samples"}


def hidden_names() -> set[str]:
    doc = yaml.safe_load((FIDELITY_DIR / "realistic.yaml").read_text())
    names = set()
    for effect, params in doc["sim"]["realism"].items():
        names.update(k for k in params if k not in GENERIC)
    return names


def code_files():
    for top in ("services", "orchestrator", "protocol"):
        for path in (ROOT / top).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            if rel in ALLOWED_FILES or rel.startswith(ALLOWED_PREFIXES):
                continue
            yield rel, path.read_text()


def test_every_effect_has_parameters_and_a_switch():
    doc = yaml.safe_load((FIDELITY_DIR / "realistic.yaml").read_text())
    assert set(doc["sim"]["realism"]) == set(EFFECTS)
    assert all(doc["sim"]["realism"][e]["enabled"] is True for e in EFFECTS)
    assert len(hidden_names()) >= 25


def test_no_service_or_orchestrator_file_names_a_hidden_parameter():
    names = hidden_names()
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, names))) + r")\b")
    # the loaders and the section itself: reading any of them would hand a service the hidden rig
    loaders = re.compile(r"\b(realism|fidelity_overrides|FIDELITY_DIR|load_sim_params|sim_params|load_scenario)\b"
                         r"|scenarios/fidelity|hardware_sim\.(params|world|tool|asap|manipulator|render|eye|laser)\b")
    offenders = []
    for rel, text in code_files():
        for m in list(pattern.finditer(text)) + list(loaders.finditer(text)):
            offenders.append(f"{rel}: {m.group(0)}")
    assert not offenders, offenders


def test_the_check_sees_a_planted_name(tmp_path):
    """The scan is not vacuous: a planted reference is caught by the same patterns."""
    names = hidden_names()
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, names))) + r")\b")
    assert pattern.search("k = params.realism.bent_fibre.arc_ratio")
    assert pattern.search("x = cfg['corner_shift_px']")
    assert not pattern.search("vision_latency_ms = 20.0")
