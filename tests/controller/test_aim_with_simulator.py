"""The deployed servo (configs/controller.yaml: the aim point) on hardware_sim's realistic rig, whose
Stewart platform (speed-, acceleration-limited legs, a 40 Hz loop, deadband) the incremental eq. 13+15
limit-cycles against. The true beam (+10 um, 20 ms late) stands in for vision and the software starts
from the nominal offset (test_with_simulator's harness): the servo's part alone, no calibration error.
"""
from pathlib import Path

import pytest
import yaml

from test_with_simulator import run_world

CONFIG = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "controller.yaml").read_text())["controller"]


@pytest.mark.parametrize("scenario", ["clamped", "handheld"])
def test_aim_servo_burns_the_ring_on_the_stewart_platform(scenario):
    ctrl, errs, t_ns, _, _ = run_world(scenario, 100.0, max_s=8.0, fidelity="realistic", config=CONFIG)
    old, old_errs, _, _, _ = run_world(scenario, 100.0, max_s=8.0, fidelity="realistic", config={})
    print(f"\n{scenario} realistic 100 um: aim {len(errs)}/32 mean {errs.mean():.1f} max {errs.max():.1f} um "
          f"in {t_ns * 1e-9:.2f} s; incremental {len(old_errs)}/32 in 8 s")
    assert ctrl.program_done and len(errs) == 32
    # seen: clamped mean 34.6 max 84.2, handheld 46.5 / 101.5 um (the treatment beam runs 25 um beside
    # the aiming beam the servo sees), 3.32 s
    assert errs.mean() < 60.0 and errs.max() < 130.0 and t_ns * 1e-9 < 6.0
    assert len(old_errs) < 24      # the incremental law's limit cycle (why the servo changed)
