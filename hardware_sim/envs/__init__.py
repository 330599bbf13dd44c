"""Gymnasium environments over the simulator. Importing this package registers them:

    import gymnasium as gym
    import hardware_sim.envs  # noqa: F401  (gymnasium 1.x finds third-party envs by import)
    env = gym.make("micron/Photocoag-v0", scenario="handheld", images=True)

or, with no import, `gym.make("hardware_sim.envs:micron/Photocoag-v0")`.
"""
import gymnasium as gym

ENV_ID = "micron/Photocoag-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="hardware_sim.envs.photocoag:PhotocoagEnv")

__all__ = ["ENV_ID"]
