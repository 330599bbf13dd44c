"""micron/Photocoag-v0: the Gymnasium contract, determinism, no truth in the observation, fail-closed
firing, and the project's controller (vision on the images + the controller core) burning the plan.

One calibrated rig (clamped, seed 1, the quick calibration) is built once for the module: the env
caches it per process, so every test after the first resets in milliseconds.
"""
import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hardware_sim.envs  # noqa: F401  (registers the env)
from hardware_sim.world import World

ROOT = Path(__file__).resolve().parents[2]
KW = dict(scenario="clamped", calibration="quick", rig_seed=1)
STATE_KEYS = {"asap", "time_s", "goal_mm", "target_uv_mm", "target_index", "laser_fired", "fire_refused"}
IMAGE_KEYS = {"images", "frame_new", "frame_time_s"}


def make(**kw):
    return gym.make("micron/Photocoag-v0", **{**KW, **kw})


def rollout(env, seed, actions):
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def wander(n, seed, fire_every=0):
    """Small random tip moves; a fire flag every `fire_every` steps (never when 0)."""
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-0.02, 0.02, (n, 4)).astype(np.float32)
    acts[:, 3] = -1.0
    if fire_every:
        acts[fire_every - 1::fire_every, 3] = 1.0
    return acts


def test_check_env_and_registration():
    check_env(make().unwrapped)
    env = gym.make("hardware_sim.envs:micron/Photocoag-v0", **KW)    # the "module:id" form needs no import
    assert env.spec.id == "micron/Photocoag-v0"
    obs, info = env.reset(seed=3)
    assert set(obs) == STATE_KEYS and obs in env.observation_space
    assert len(info["rig"]["targets_uv_mm"]) == 32 and info["burns_done"] == 0


def test_same_seed_and_actions_same_rollout_other_seed_differs():
    acts = wander(400, 7, fire_every=150)
    a = rollout(make(), 11, acts)
    b = rollout(make(), 11, acts)
    c = rollout(make(), 12, acts)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for part_x, part_y in zip(x, y):
            assert gym.utils.env_checker.data_equivalence(part_x, part_y, exact=True)
    assert not np.array_equal(a[-1][0]["asap"], c[-1][0]["asap"])
    assert a[-1][-1]["burns_done"] >= 1 or a[-1][-1]["refused_fires"] >= 1   # the fires were handled


def test_observation_carries_no_truth(monkeypatch):
    """Stepping without a pulse never reads the simulator's truth; a pulse reads it only for the reward:
    with the truth's burns shifted 1 mm the observations stay the same and the reward changes."""
    env = make(images=True, fire_tolerance_um=1e9)   # the pulse at reset lands wherever the beam is
    obs, info = env.reset(seed=5)
    assert set(obs) == STATE_KEYS | IMAGE_KEYS
    w = env.unwrapped.world
    truth = w.truth()
    rig = info["rig"]
    # the rig's knowledge is the pipeline's estimate, not the simulator's values
    assert not np.allclose(rig["tip_offset_mm"], truth.tip_offset_mm, atol=1e-4)
    assert not np.allclose(rig["M_left"] / rig["M_left"][2, 3], truth.M_left / truth.M_left[2, 3], atol=1e-6)
    # the poses are the tracker's measurements (noisy), not the platform's true pose
    assert 0 < np.linalg.norm(obs["asap"][-1, :3] - truth.platform_p_mm) < 0.05

    def no_truth(self):
        raise AssertionError("the observation path read the simulator's truth")

    monkeypatch.setattr(World, "truth", no_truth)
    for a in wander(120, 1):
        obs, *_ = env.step(a)
    monkeypatch.undo()

    real_truth = World.truth

    def shifted(self):
        tr = real_truth(self)
        burns = tuple(type(b)(**{**b.__dict__, "center_eye_mm": b.center_eye_mm + np.array([1.0, 0.0, 0.0])})
                      for b in tr.burns)
        return type(tr)(**{**{k: getattr(tr, k) for k in tr.__dataclass_fields__}, "burns": burns})

    fire = np.array([0, 0, 0, 1], np.float32)
    runs = []
    for patch in (False, True):
        if patch:
            monkeypatch.setattr(World, "truth", shifted)
        env.reset(seed=5)
        runs.append(env.step(fire))
    (o1, r1, *_), (o2, r2, *_) = runs
    assert o1["laser_fired"] == 1
    for k in o1:
        assert np.array_equal(o1[k], o2[k]), k
    assert r1 != r2


def test_fail_closed_refusals_do_nothing_and_are_counted():
    env = make(time_limit_s=1.0, fire_tolerance_um=1e9)    # the depth alone (the aim: a test below)
    obs, info = env.reset(seed=2)
    u = env.unwrapped
    up = -u.rig.tool_axis      # away from the surface
    # 1 mm up the probe: the tip leaves the depth window (+-0.3 mm around 3 mm)
    inc = np.r_[up * 1.0 / u.max_increment_mm / 10, -1.0].astype(np.float32)
    for _ in range(10):
        obs, *_ = env.step(inc)
    for _ in range(100):
        obs, *_ = env.step(np.array([0, 0, 0, -1], np.float32))
    obs, r, term, trunc, info = env.step(np.array([0, 0, 0, 1], np.float32))
    assert obs["fire_refused"] == 1 and info["refusals"] == {"depth_out_of_range": 1}
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.array([0, 0, 0, 0], np.float32))
        assert obs["laser_fired"] == 0
    assert info["burns_done"] == 0 and not term
    assert u.world.truth().burns == ()


def test_time_limit_truncates():
    env = make(time_limit_s=0.05)
    env.reset(seed=1)
    steps, trunc = 0, False
    while not trunc:
        _, r, term, trunc, info = env.step(np.zeros(4, np.float32))
        steps += 1
        assert not term and r == pytest.approx(-0.001)
    assert steps == 50 and info["end"] == "time_limit"


def test_vector_env_steps_several_at_once():
    envs = gym.make_vec("micron/Photocoag-v0", num_envs=2, vectorization_mode="sync", **KW)
    obs, info = envs.reset(seed=[1, 2])
    assert obs["asap"].shape == (2, 1, 14)
    for _ in range(20):
        obs, r, term, trunc, info = envs.step(np.zeros((2, 4), np.float32))
    assert r.shape == (2,) and not np.array_equal(obs["asap"][0], obs["asap"][1])
    envs.close()


def test_wrapped_controller_burns_the_whole_pattern():
    spec = importlib.util.spec_from_file_location("photocoag_controller", ROOT / "examples" / "photocoag_controller.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    env = make(images=True, random_start_s=0.0)
    res = mod.run_episode(env, mod.ControllerPolicy(env.unwrapped.max_increment_mm, 100.0), seed=1)
    print(f"\nenv controller clamped 100 um (quick calibration): {res['burnt']}/{res['planned']} burnt, "
          f"mean {res['mean_um']:.1f} max {res['max_um']:.1f} um, treat {res['treat_time_s']:.2f} s, "
          f"refusals {res['refusals']}")
    assert res["end"] == "done" and res["burnt"] == res["planned"] == 32
    assert res["max_um"] < 100.0 and res["refusals"] == {}


def test_fire_into_an_avoidance_zone_is_refused():
    env = make(time_limit_s=2.0)
    obs, info = env.reset(seed=2)
    rig, u = info["rig"], env.unwrapped
    c = rig["zones_mm"][0]      # the fovea's centre; the workspace's edge leaves the beam inside its disk
    tip = c + rig["d_lim_mm"] * (rig["rcm_mm"] - c) / np.linalg.norm(rig["rcm_mm"] - c)
    for _ in range(300):
        obs, *_ = env.step(np.r_[np.clip((tip - obs["goal_mm"]) / u.max_increment_mm, -1, 1), -1].astype(np.float32))
    obs, r, term, trunc, info = env.step(np.array([0, 0, 0, 1], np.float32))
    # the fovea is far from target 0 too: one refused fire, both reasons counted (as the device does)
    assert obs["fire_refused"] == 1 and info["refused_fires"] == 1
    assert info["refusals"] == {"in_avoidance_zone": 1, "beam_off_target": 1}
    assert not term and info["burns_done"] == 0


def test_fire_off_the_target_is_refused_as_the_device_does():
    env = make(time_limit_s=2.0, fire_tolerance_um=150.0)
    obs, info = env.reset(seed=2)
    rig, u = info["rig"], env.unwrapped
    t0 = rig["targets_mm"][0]
    side = np.cross(rig["tool_axis"], rig["plane_normal"])
    aim = t0 + 0.4 * side / np.linalg.norm(side)      # 0.4 mm beside target 0, on the plane
    goal = aim + rig["d_lim_mm"] * (rig["rcm_mm"] - aim) / np.linalg.norm(rig["rcm_mm"] - aim)
    for _ in range(300):
        obs, *_ = env.step(np.r_[np.clip((goal - obs["goal_mm"]) / u.max_increment_mm, -1, 1), -1].astype(np.float32))
    a = obs["asap"][-1]
    from scipy.spatial.transform import Rotation
    R = Rotation.from_quat(a[3:7]).as_matrix()
    tip, axis = a[:3] + R @ rig["tip_offset_mm"], R @ rig["tip_offset_mm"] / np.linalg.norm(rig["tip_offset_mm"])
    n = rig["plane_normal"]
    beam = tip + ((rig["plane_point_mm"] - tip) @ n) / (axis @ n) * axis
    err_um = np.linalg.norm((beam - t0) - ((beam - t0) @ n) * n) * 1e3
    assert err_um > 150.0 + 20.0       # clear of the tolerance, whatever the tremor
    obs, r, term, trunc, info = env.step(np.array([0, 0, 0, 1], np.float32))
    assert obs["fire_refused"] == 1 and info["refusals"] == {"beam_off_target": 1}
    assert info["burns_done"] == 0 and u.world.truth().burns == ()


def test_images_come_at_the_camera_rate_and_hold_frames_repeats_them():
    env, held = make(images=True), make(images=True, hold_frames=True)
    o, _ = env.reset(seed=4)
    h, _ = held.reset(seed=4)
    assert np.array_equal(o["images"], h["images"]) and o["images"].any()
    new = 0
    for _ in range(40):    # a frame every 33-34 ticks: at least one inside
        o, *_ = env.step(np.zeros(4, np.float32))
        h, *_ = held.step(np.zeros(4, np.float32))
        assert o["frame_new"] == h["frame_new"] and o in env.observation_space
        if o["frame_new"]:
            new += 1
            assert np.array_equal(o["images"], h["images"]) and o["images"].flags.writeable
        else:          # between frames: read-only zeros; the held copy is the last frame
            assert not o["images"].any() and not o["images"].flags.writeable and h["images"].any()
    assert new == 1


def test_rig_cache_on_disk_serves_other_processes(tmp_path, monkeypatch):
    """A rig calibrated once is stored in the cache directory; an AsyncVectorEnv's workers load it
    instead of calibrating (calibrating is made to fail in them) and step as the in-process env does."""
    from hardware_sim.envs import photocoag, rig as rig_mod
    make(rig_cache=str(tmp_path)).reset(seed=1)           # this process's rig, written to the cache
    assert len(list(tmp_path.glob("rig-clamped-s1-*.pkl"))) == 1
    sync = gym.make_vec("micron/Photocoag-v0", num_envs=2, vectorization_mode="sync", **KW)
    acts = np.tile(wander(30, 3)[:, None, :], (1, 2, 1))
    expect = [sync.reset(seed=[5, 6])[0]] + [sync.step(a)[0] for a in acts]
    sync.close()
    saved = dict(photocoag._CACHE)
    photocoag._CACHE.clear()

    def no_calibration(*args, **kwargs):
        raise AssertionError("a worker calibrated instead of loading the cached rig")

    monkeypatch.setattr(rig_mod, "prepare", no_calibration)   # inherited by the forked workers
    try:
        envs = gym.make_vec("micron/Photocoag-v0", num_envs=2, vectorization_mode="async",
                            vector_kwargs={"context": "fork"}, rig_cache=str(tmp_path), **KW)
        got = [envs.reset(seed=[5, 6])[0]] + [envs.step(a)[0] for a in acts]
        envs.close()
    finally:
        photocoag._CACHE.update(saved)
    for x, y in zip(expect, got):
        assert gym.utils.env_checker.data_equivalence(x, y, exact=True)
    assert not np.array_equal(got[-1]["asap"][0], got[-1]["asap"][1])
