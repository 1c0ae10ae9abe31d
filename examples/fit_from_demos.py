"""From demonstrations to a Gymnasium env with a learned reward, in four steps.

1. Load demonstrations: a demos.npz file (the schema is in docs/cli.md; make one with
   ``gym-drex demos``). By default, the repository's weak HalfCheetah demos.
2. Learn a reward with D-REX: ``gym_drex.fit`` (behaviour cloning, noisy rollouts,
   automatic ranking, T-REX reward learning, ONNX export). No true reward is used.
3. Install the model folder into a model store with ``gym_drex.store.install``. The
   store is a temporary one here (``GYM_DREX_HOME`` points at a temporary folder), so
   your own store is left alone. Installing registers the model's id at once.
4. ``gym.make`` the new id and train PPO on the learned reward for a few steps.

Run from the repository root (needs ``pip install 'gym-drex[train]'``)::

    python examples/fit_from_demos.py                  # tiny fit + 2048 PPO steps, < 1 min
    python examples/fit_from_demos.py --full           # FitConfig defaults + 100k PPO steps
    python examples/fit_from_demos.py --demos tests/data/pendulum_demos.npz

The default budget is only a smoke run: its reward is fit on a handful of short
rollouts. ``--full`` is the real recipe (several minutes of CPU for the fit).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3 import PPO

import gym_drex
from gym_drex import store

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DEMOS = REPO / "benchmarks" / "demos" / "halfcheetah.npz"

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--demos", type=Path, default=DEFAULT_DEMOS, help="a demos.npz file")
parser.add_argument("--full", action="store_true", help="FitConfig defaults, 100k PPO steps")
parser.add_argument("--ppo-steps", type=int, default=None, help="PPO steps (default 2048)")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
ppo_steps = args.ppo_steps or (100_000 if args.full else 2048)
# One torch thread: the fit's nets and PPO's are small, and on a machine with few
# cores torch's default thread pool costs more than it gives. Measured on a 2-core
# machine: 20k SB3 PPO steps took 408 s with torch's default threads, 48 s
# with one. (gym_drex.fit runs on one thread anyway, which also keeps it reproducible.)
torch.set_num_threads(1)

# -- 1. Demonstrations. The true rewards in the file are only ever reported.
demos = gym_drex.Demonstrations.load(args.demos)
print(f"demos: {demos}")
if demos.returns is not None:
    print(f"  demonstrator's true returns: mean {demos.returns.mean():.1f}")

# -- 2. D-REX. The tiny config keeps every stage but shrinks its budget to seconds:
# fewer noise levels, rollouts and pairs, short rollouts, few epochs. The method
# itself (the preset's constants) is the same as in a full fit.
if args.full:
    config = gym_drex.FitConfig(seed=args.seed)  # the improved preset, full size
else:
    config = gym_drex.FitConfig(
        seed=args.seed,
        noise_levels=4,
        rollouts_per_level=3,
        eval_rollouts_per_level=1,
        horizon=100,
        n_pairs=300,
        n_val_pairs=60,
        bc_max_epochs=20,
        reward_max_epochs=3,
    )

# A name of our own, so the new model cannot clash with a bundled DREX-<Env>-v0.
env_name = demos.env_id.split(":")[-1].split("/")[-1].rsplit("-v", 1)[0]
model_id = f"DREX-My{env_name}-v0"

with tempfile.TemporaryDirectory(prefix="gym-drex-example-") as tmp:
    os.environ["GYM_DREX_HOME"] = str(Path(tmp) / "home")  # a throwaway model store

    start = time.perf_counter()
    result = gym_drex.fit(demos, config=config, out_dir=Path(tmp) / "fitted", model_id=model_id)
    metrics = result.card["metrics"]
    print(
        f"fit: {time.perf_counter() - start:.1f} s, held-out pair accuracy "
        f"{metrics['pair_accuracy']:.3f}, correlation of learned with true return "
        f"{metrics['pearson']:.3f}"
    )
    print(f"  model folder: {sorted(p.name for p in result.out_dir.iterdir())}")

    # -- 3. Install: checks the sha256, loads the model, matches its spaces to the env.
    entry = store.install(result.out_dir)
    print(f"installed {entry.id} (base env {entry.env_id}) into {entry.path}")
    print(f"  store now holds: {[e.id for e in store.find_models()]}")

    # -- 4. The id works like any Gymnasium id: gym.make, SB3, `--env-id` flags.
    env = gym.make(model_id)
    print(f"gym.make({model_id!r}) -> {env}")
    model = PPO("MlpPolicy", env, n_steps=min(2048, ppo_steps), seed=args.seed, device="cpu")
    start = time.perf_counter()
    model.learn(total_timesteps=ppo_steps)
    seconds = time.perf_counter() - start
    print(f"PPO: {model.num_timesteps} steps on the learned reward in {seconds:.1f} s")

    # One deterministic episode: the learned return PPO optimises, and the true one.
    obs, _ = env.reset(seed=args.seed + 1000)
    learned = true = 0.0
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        learned += float(reward)
        true += float(info["original_env_rew"])
        done = terminated or truncated
    print(f"evaluation episode: learned return {learned:.1f}, true return {true:.1f}")
    env.close()
