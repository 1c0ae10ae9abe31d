"""PPO from Stable-Baselines3 on a learned reward, evaluated on the true one.

Shows that a gym-drex env is an ordinary Gymnasium id: SB3's ``make_vec_env`` builds
``"gym_drex:DREX-HalfCheetah-v0"`` in SubprocVecEnv worker processes (the
``gym_drex:`` prefix makes Gymnasium import gym_drex in each worker, which registers
the id). PPO only ever sees the learned reward. The env's own reward is carried
along in ``info["original_env_rew"]``, so the script logs both returns while it
trains (``rollout/learned_ep_rew_mean`` and ``rollout/true_ep_rew_mean``) and in a
final deterministic evaluation.

Run (needs ``pip install 'gym-drex[train]'``)::

    python examples/train_ppo_sb3.py            # 4096 steps: a smoke run, < 1 min
    python examples/train_ppo_sb3.py --full     # 1M steps (an hour or more on a laptop CPU)

The PPO settings are the RL Baselines3 Zoo's tuned ones for HalfCheetah, with
VecNormalize on observations and rewards.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

ENV_ID = "gym_drex:DREX-HalfCheetah-v0"


class BothReturns(BaseCallback):
    """Log the learned and the true return of each finished training episode.

    The Monitor that ``make_vec_env`` puts around each env sees the learned reward and
    reports it in ``info["episode"]``; the true reward is summed here from
    ``info["original_env_rew"]``. Both are unaffected by VecNormalize's reward scaling.
    """

    def _on_training_start(self) -> None:
        self.true_sum = np.zeros(self.training_env.num_envs)
        self.learned, self.true = [], []

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals["infos"]):
            self.true_sum[i] += info["original_env_rew"]
            if "episode" in info:  # this sub-env's episode just ended
                self.learned.append(info["episode"]["r"])
                self.true.append(self.true_sum[i])
                self.true_sum[i] = 0.0
        if self.learned:
            self.logger.record("rollout/learned_ep_rew_mean", np.mean(self.learned[-20:]))
            self.logger.record("rollout/true_ep_rew_mean", np.mean(self.true[-20:]))
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="train for 1M steps")
    parser.add_argument("--timesteps", type=int, default=None, help="PPO steps (default 4096)")
    parser.add_argument("--n-envs", type=int, default=4, help="SubprocVecEnv worker processes")
    parser.add_argument("--eval-episodes", type=int, default=None, help="default 1 (5 with --full)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    timesteps = args.timesteps or (1_000_000 if args.full else 4096)
    eval_episodes = args.eval_episodes or (5 if args.full else 1)
    # One torch thread: PPO's networks here are small, and on a machine with few cores
    # torch's default thread pool spends more time synchronising than computing, and
    # competes with the env workers for the cores. Measured on a 2-core machine:
    # 20k SB3 PPO steps took 408 s with torch's default threads, 48 s with
    # one. Parallelism comes from the SubprocVecEnv worker processes instead.
    torch.set_num_threads(1)

    # -- Envs: n worker processes, each running gym.make(ENV_ID).
    venv = make_vec_env(ENV_ID, n_envs=args.n_envs, seed=args.seed, vec_env_cls=SubprocVecEnv)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=0.98)

    # -- PPO with the zoo's HalfCheetah settings (n_steps is per env).
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=512,
        batch_size=64,
        gamma=0.98,
        gae_lambda=0.92,
        learning_rate=2.0633e-05,
        ent_coef=0.000401762,
        clip_range=0.1,
        n_epochs=20,
        max_grad_norm=0.8,
        vf_coef=0.58096,
        policy_kwargs=dict(
            log_std_init=-2,
            ortho_init=False,
            activation_fn=torch.nn.ReLU,
            net_arch=dict(pi=[256, 256], vf=[256, 256]),
        ),
        seed=args.seed,
        device="cpu",
        verbose=1,
    )
    start = time.perf_counter()
    returns = BothReturns()
    model.learn(total_timesteps=timesteps, callback=returns)
    print(f"trained {model.num_timesteps} steps in {time.perf_counter() - start:.1f} s")
    if returns.learned:
        print(
            f"{len(returns.learned)} training episodes: mean learned return "
            f"{np.mean(returns.learned):.1f}, mean true return {np.mean(returns.true):.1f}"
        )
    venv.close()

    # -- Evaluation: deterministic episodes in a fresh env. PPO saw normalised
    # observations, so the same (frozen) normalisation is applied here.
    env = gym.make(ENV_ID)
    for ep in range(eval_episodes):
        obs, _ = env.reset(seed=args.seed + 10_000 + ep)
        learned = true = 0.0
        done = False
        while not done:
            action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            learned += float(reward)
            true += float(info["original_env_rew"])
            done = terminated or truncated
        print(f"eval episode {ep}: learned return {learned:8.1f}   true return {true:8.1f}")
    env.close()


# SubprocVecEnv starts workers that import this file; the guard keeps them from
# running it.
if __name__ == "__main__":
    main()
