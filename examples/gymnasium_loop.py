"""A plain Gymnasium loop on a learned reward: no RL library, just the wrappers.

Shows the two runtime wrappers on the bundled HalfCheetah reward
(``DREX-HalfCheetah-v0``, a D-REX reward learned from weak demonstrations):

* ``gym_drex.LearnedRewardWrapper`` on one env: each step returns the learned reward
  and keeps the env's own in ``info["original_env_rew"]``;
* ``gym_drex.LearnedRewardVectorWrapper`` on ``gym.make_vec("HalfCheetah-v5",
  num_envs=4)``: one batched ONNX call per step for all four sub-envs.

Both run two simple policies, standing still (zero torques) and random torques, and
print the learned and the true (original) return of each. Only gymnasium, numpy and
onnxruntime are needed (``pip install gym-drex``; no torch).

Run::

    python examples/gymnasium_loop.py           # 200 steps per rollout, a few seconds
    python examples/gymnasium_loop.py --full    # whole 1000-step episodes

``gym.make("DREX-HalfCheetah-v0")`` (after ``import gym_drex``) builds the same
single env in one call; the wrappers are what to use for an env you make yourself.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import gym_drex
from gym_drex import store

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--full", action="store_true", help="run whole 1000-step episodes")
parser.add_argument("--steps", type=int, default=None, help="steps per rollout (default 200)")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
steps = args.steps or (1000 if args.full else 200)

# The bundled model: a folder with model.onnx and card.json. Load it once and share
# it between wrappers (a RewardModel holds one onnxruntime session).
entry = store.get_model("DREX-HalfCheetah-v0")
model = gym_drex.RewardModel.load(entry.path)
print(f"reward model: {model}")


def policies(action_space: gym.Space) -> dict:
    """Two hand-made policies: obs -> action (batched for a vector env's space)."""
    zeros = np.zeros(action_space.shape, dtype=action_space.dtype)
    return {"still": lambda obs: zeros, "random": lambda obs: action_space.sample()}


# -- One env: LearnedRewardWrapper.
env = gym_drex.LearnedRewardWrapper(gym.make("HalfCheetah-v5"), model)
env.action_space.seed(args.seed)
print(f"\nsingle env, {steps} steps per rollout")
for name, policy in policies(env.action_space).items():
    obs, info = env.reset(seed=args.seed)
    learned = true = 0.0
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        learned += reward
        true += info["original_env_rew"]
        if t < 3 and name == "random":
            original = info["original_env_rew"]
            print(f"  step {t}: learned reward {reward:+.3f}, original {original:+.3f}")
        if terminated or truncated:  # HalfCheetah never terminates; its limit is 1000
            obs, info = env.reset()
    print(f"  {name:>6}: learned return {learned:8.1f}   true return {true:8.1f}")
env.close()

# -- A vector env: LearnedRewardVectorWrapper, one model call per step for all envs.
envs = gym_drex.LearnedRewardVectorWrapper(gym.make_vec("HalfCheetah-v5", num_envs=4), model)
envs.action_space.seed(args.seed)
print(f"\nvector env, {envs.num_envs} sub-envs, {steps} steps per rollout")
for name, policy in policies(envs.action_space).items():
    obs, info = envs.reset(seed=args.seed)
    learned = np.zeros(envs.num_envs)
    true = np.zeros(envs.num_envs)
    for _ in range(steps):
        obs, rewards, terminations, truncations, info = envs.step(policy(obs))
        learned += rewards
        true += info["original_env_rew"]
        # The default autoreset mode (NEXT_STEP) resets a finished sub-env on the next
        # step, which gives reward 0 in both columns; nothing to do here.
    print(f"  {name:>6}: learned returns {np.round(learned, 1)}   true returns {np.round(true, 1)}")
envs.close()
