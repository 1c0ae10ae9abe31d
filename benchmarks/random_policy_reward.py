"""What a reward model pays a random policy, per step, in the env with its termination.

A candidate guard for the absorbing offset (RESULTS.md, "What to try next"): PPO
starts close to a random policy, so if the states a random policy visits scored
below 0, ending an episode early would pay from the first update. This measures it:
uniform random actions (seeded), episodes reset with seeds ``seed .. seed+n-1``, the
model's mean reward over every step before the termination. The true reward is not
read. Nothing is written.

``--fixed-horizon`` instead plays 1000 steps with ``terminate_when_unhealthy=False``
and splits the steps at the first unhealthy one: what the reward pays before the
fall, and for lying on the floor after it (README, "Termination").

    python benchmarks/random_policy_reward.py Ant-v5 models/ant runs/cand/ant_abs
    python benchmarks/random_policy_reward.py Hopper-v5 models/hopper --fixed-horizon
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np


def play(path: str, env_id: str, episodes: int, seed: int, fixed_horizon: bool = False):
    """Per episode: the model's rewards of a uniform random policy's next observations,
    and whether the env was healthy at each (all True unless ``fixed_horizon``)."""
    from gym_drex import RewardModel

    model = RewardModel.load(path)
    env = gym.make(env_id, **({"terminate_when_unhealthy": False} if fixed_horizon else {}))
    env.action_space.seed(seed)
    out = []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            obs, acts, healthy = [], [], []
            done = False
            while not done:
                act = env.action_space.sample()
                o, _, terminated, truncated, _ = env.step(act)
                obs.append(o)
                acts.append(act)
                healthy.append(not fixed_horizon or bool(env.unwrapped.is_healthy))
                done = terminated or truncated
            o = np.asarray(obs, np.float32)
            a = np.asarray(acts, np.float32) if model.uses_action else None
            before = np.minimum.accumulate(np.asarray(healthy))  # False from the first fall on
            out.append((model(o, a), before))
    finally:
        env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    ap.add_argument("models", nargs="+", help="model folders or .onnx files")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fixed-horizon", action="store_true",
                    help="no termination; the steps before and after the first fall")  # fmt: skip
    a = ap.parse_args()
    for path in a.models:
        eps = play(path, a.env, a.episodes, a.seed, a.fixed_horizon)
        r = np.concatenate([e[0] for e in eps])
        up = np.concatenate([e[1] for e in eps])
        if not a.fixed_horizon:
            length = np.mean([len(e[0]) for e in eps])
            print(f"{path}: {r.mean():.3f} a step, episodes of {length:.0f} steps on average")
            continue
        down = r[~up]
        print(f"{path}: before the fall {r[up].mean():.3f} a step ({up.sum()} steps), "
              f"after it {down.mean():.3f} ({len(down)} steps; max {down.max():.3f})")  # fmt: skip


if __name__ == "__main__":
    main()
