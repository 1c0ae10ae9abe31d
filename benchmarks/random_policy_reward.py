"""What a reward model pays a random policy, per step, in the env with its termination.

A candidate guard for the absorbing offset (RESULTS.md, "What to try next"): PPO
starts close to a random policy, so if the states a random policy visits scored
below 0, ending an episode early would pay from the first update. This measures it:
uniform random actions (seeded), episodes reset with seeds ``seed .. seed+n-1``, the
model's mean reward over every step before the termination. The true reward is not
read. Nothing is written.

    python benchmarks/random_policy_reward.py Ant-v5 models/ant runs/cand/ant_abs
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np


def random_policy_reward(path: str, env_id: str, episodes: int, seed: int) -> tuple[float, float]:
    """(mean reward per step, mean episode length) of a uniform random policy."""
    from gym_drex import RewardModel

    model = RewardModel.load(path)
    env = gym.make(env_id)
    env.action_space.seed(seed)
    rewards, lengths = [], []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            obs, acts = [], []
            done = False
            while not done:
                act = env.action_space.sample()
                o, _, terminated, truncated, _ = env.step(act)
                obs.append(o)
                acts.append(act)
                done = terminated or truncated
            o = np.asarray(obs, np.float32)
            a = np.asarray(acts, np.float32) if model.uses_action else None
            rewards.append(model(o, a))
            lengths.append(len(o))
    finally:
        env.close()
    return float(np.concatenate(rewards).mean()), float(np.mean(lengths))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    ap.add_argument("models", nargs="+", help="model folders or .onnx files")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    for path in a.models:
        per_step, length = random_policy_reward(path, a.env, a.episodes, a.seed)
        print(f"{path}: {per_step:.3f} a step, episodes of {length:.0f} steps on average")


if __name__ == "__main__":
    main()
