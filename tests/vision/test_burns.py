"""Burns found in the live images after their pulse (services/vision/burns.py), on rendered frames."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from hardware_sim import World
from hardware_sim.render import distort_points
from services.vision.burns import BurnWatch, find_burn_px


def _burn_then_move(fidelity: str, scenario: str = "handheld", seed: int = 1):
    """A world that burnt once at rest and then moved its tip 0.6 mm: (world, the burn's true pixels
    per camera, the frame pair after the move, the aiming beam's true pixels at the shot)."""
    w = World.from_scenario(scenario, seed=seed, fidelity=fidelity)
    t = w.truth()
    w.set_goal(t.tip_mm, w.rcm_mm, None)
    w.set_enabled(True)
    w.set_laser_armed(True)
    w.run(200)
    beam_at_shot = w.truth().beam_hit_mm
    assert w.request_fire() is not None
    w.run(60)
    w.set_goal(w.truth().tip_mm + np.array([0.6, 0.0, 0.0]), w.rcm_mm, None)
    w.run(300)
    while not w.step().frame_due:
        pass
    pair = w.render_pair()
    X = w.truth().burns[0].center_now_mm      # the eye may have moved since
    rz = w.params.realism.distortion

    def seen(cam, i, P):
        uv = cam.project(P)
        return distort_points(cam, rz, i, uv) if rz.enabled else uv
    burn_px = [seen(c, i, X) for i, c in enumerate(w.cameras)]
    aim_px = [seen(c, i, beam_at_shot) for i, c in enumerate(w.cameras)]
    return w, burn_px, pair, aim_px


@pytest.mark.parametrize("fidelity,scenario,tol_px", [("ideal", "clamped", 0.5), ("realistic", "handheld", 1.0),
                                                      ("realistic", "phantom", 1.5)])
def test_the_burn_is_found_where_the_camera_shows_it(fidelity, scenario, tol_px):
    w, burn_px, pair, aim_px = _burn_then_move(fidelity, scenario)
    for img, want, aim in zip(pair, burn_px, aim_px):
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        got, why = find_burn_px(grey, aim + [4.0, -3.0])       # searched around a beam seen a little off
        assert why == "ok" and np.linalg.norm(got - want) < tol_px, (got, want)
        # an earlier burn at the same spot is not taken for this one; a clean surface has none
        assert find_burn_px(grey, aim, known_px=[got])[0] is None
        if scenario != "phantom":         # the retina's vessels cross in dark spots of their own
            assert find_burn_px(grey, aim + [0.0, 150.0])[0] is None


def test_the_watch_waits_for_the_beam_to_leave_and_gives_up():
    w, burn_px, pair, aim_px = _burn_then_move("realistic")
    greys = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in pair]
    watch = BurnWatch()
    watch.shot(7, 0, stamp_ns=1_000_000_000, pulse_ns=20_000_000, left_px=aim_px[0], right_px=aim_px[1])
    assert watch.look(1_040_000_000, *greys) == []                 # still settling
    assert watch.look(1_100_000_000, *greys, aim_px[0] + 5, None) == []   # the beam is still on the spot
    (shot, pl, pr), = watch.look(1_133_000_000, *greys, aim_px[0] + 60, aim_px[1] + 60)
    assert shot.target_id == 7 and np.linalg.norm(pl - burn_px[0]) < 1.0 and np.linalg.norm(pr - burn_px[1]) < 1.0
    assert not watch.pending
    # a second shot at the same spot finds only the known burn: it waits, then is given up
    watch.shot(8, 1, stamp_ns=2_000_000_000, pulse_ns=20_000_000, left_px=aim_px[0], right_px=aim_px[1])
    assert watch.look(2_100_000_000, *greys) == [] and watch.pending
    assert watch.look(2_700_000_000, *greys) == [] and not watch.pending and watch.given_up == 1
