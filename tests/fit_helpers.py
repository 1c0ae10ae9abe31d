"""Small demos and configs shared by the training tests (no SB3 needed)."""

import gymnasium as gym
import numpy as np

from gym_drex import Demonstrations
from gym_drex.fit.config import FitConfig


def pd_action(o: np.ndarray) -> np.ndarray:
    """A decent hand-written Pendulum controller: the demonstrator of the tests."""
    th = np.arctan2(o[1], o[0])
    return np.clip([-2.0 * th - 0.5 * o[2]], -2, 2).astype(np.float32)


def pendulum_demos(n_episodes: int = 2, steps: int = 100, env_id: str = "Pendulum-v1"):
    env = gym.make(env_id)
    eps = []
    for i in range(n_episodes):
        o, _ = env.reset(seed=i)
        obs, acts, rews = [o], [], []
        for _ in range(steps):
            a = pd_action(o)
            o, r, _, _, _ = env.step(a)
            obs.append(o)
            acts.append(a)
            rews.append(r)
        eps.append({"obs": np.array(obs), "acts": np.array(acts), "rews": np.array(rews)})
    env.close()
    return Demonstrations.from_episodes(env_id, eps)


#: A budget small enough for a fit in about a second (the method is the preset's).
TINY = dict(noise_levels=4, rollouts_per_level=3, eval_rollouts_per_level=1, horizon=60,
            n_pairs=200, n_val_pairs=50, bc_max_epochs=20, reward_max_epochs=3)  # fmt: skip


def tiny_config(**kw) -> FitConfig:
    """A FitConfig on the :data:`TINY` budget; ``kw`` overrides any field."""
    return FitConfig(**{**TINY, **kw})
