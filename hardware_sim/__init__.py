"""Pure simulation core of the platform: hand, Micron, probe, eye, ASAP, cameras, laser (no networking).

    from hardware_sim import World
    w = World.from_scenario("clamped", seed=1)     # or World(load_sim_params(...), seed)
    w.set_goal(tip_mm, rcm_mm, offset_mm)          # applied from the next tick
    w.set_enabled(True); w.set_laser_armed(True)
    out = w.step()                                 # StepOutput: stamp_ns, asap, frame_due, frame_index,
                                                   #             laser_events, saturated
    if out.frame_due:
        left, right = w.render_pair()              # 800x600 bgr8 uint8
    bid = w.request_fire()                         # burn id or None
    w.truth()                                      # Truth (scoring and tests only)
    img, mapping = w.postop_image()                # top-down scan in eye-frame (x, y)

Modules: params (scenario YAML -> dataclasses), geometry, streams (named seeded RNG streams), tool,
eye, hand (tremor, drift, manual operator), manipulator, asap, cameras, texture, render, laser,
world; scripts: snapshot, bench, manual_trial.
"""
# Imported on first use (PEP 562): `micron` registers the sim verbs at every start, and the world pulls
# in SciPy and OpenCV, which a verb that only checks its arguments should not wait for.
_LAZY = {"SimParams": "params", "load_scenario": "params", "load_sim_params": "params", "sim_params": "params",
         "PostopMapping": "render", "BurnTruth": "world", "StepOutput": "world", "Truth": "world", "World": "world"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["World", "StepOutput", "Truth", "BurnTruth", "PostopMapping", "SimParams",
           "load_scenario", "load_sim_params", "sim_params"]
