"""Custom envs that tests register, to exercise `--env-module` and `module:EnvId`.

``DrexTestNoisyPendulum-v0`` is Pendulum-v1 whose reward is replaced by seeded noise:
fitting on it must give the same reward model as fitting on Pendulum-v1, which proves
that the env's reward never reaches reward learning.
"""

import gymnasium as gym
import numpy as np


class NoisyReward(gym.Wrapper):
    """Replace the env's reward by standard-normal noise."""

    def __init__(self, env):
        super().__init__(env)
        self._rng = np.random.default_rng(12345)

    def step(self, action):
        obs, _, term, trunc, info = self.env.step(action)
        return obs, float(self._rng.normal() * 1000), term, trunc, info


def make_noisy_pendulum(**kwargs):
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    return NoisyReward(PendulumEnv(**kwargs))


if "DrexTestNoisyPendulum-v0" not in gym.registry:
    gym.register(
        "DrexTestNoisyPendulum-v0",
        entry_point="drex_test_envs:make_noisy_pendulum",
        max_episode_steps=200,
    )


class DictObs(gym.ObservationWrapper):
    """Pendulum with a Dict observation, to test Dict spaces through fit and the wrapper."""

    def __init__(self, env):
        super().__init__(env)
        box = env.observation_space
        self.observation_space = gym.spaces.Dict({
            "angle": gym.spaces.Box(box.low[:2], box.high[:2], dtype=box.dtype),
            "velocity": gym.spaces.Box(box.low[2:], box.high[2:], dtype=box.dtype),
        })  # fmt: skip

    def observation(self, obs):
        return {"angle": obs[:2], "velocity": obs[2:]}


def make_dict_pendulum(**kwargs):
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    return DictObs(PendulumEnv(**kwargs))


if "DrexTestDictPendulum-v0" not in gym.registry:
    gym.register(
        "DrexTestDictPendulum-v0", entry_point="drex_test_envs:make_dict_pendulum",
        max_episode_steps=200,
    )  # fmt: skip
