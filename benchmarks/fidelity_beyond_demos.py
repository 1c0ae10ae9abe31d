"""Reward fidelity on trajectories better than the demonstrator (as T-REX does).

Trains an oracle PPO (SB3 defaults, true reward) and keeps a policy snapshot every
``--every`` steps; each snapshot plays ``--episodes`` deterministic episodes of the
standard env. For every bundled or given reward model of that env, the learned
return of each episode is compared with its true return (Pearson, Spearman), over
all snapshots, so the set spans worse-than-random to better-than-demonstrator play.
One JSON line per snapshot goes to ``benchmarks/results/fidelity_<env>.jsonl``;
a rerun skips snapshots already there. ``--report`` writes the plot and a table.

    python benchmarks/fidelity_beyond_demos.py --env HalfCheetah-v5 --steps 300000
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np

HERE = Path(__file__).resolve().parent


def rollouts(model, env_id: str, episodes: int, seed: int):
    env = gym.make(env_id)
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, ret, next_obs = False, 0.0, []
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            ret += float(r)
            next_obs.append(np.asarray(obs, np.float32))
            done = term or trunc
        out.append((ret, np.stack(next_obs)))
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="HalfCheetah-v5")
    ap.add_argument("--models", nargs="*", default=None, help="model folders (default: bundled)")
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--every", type=int, default=50_000)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", action="store_true")
    a = ap.parse_args()

    from gym_drex import RewardModel, store

    paths = a.models or [str(e.path) for e in store.find_models() if e.env_id == a.env]
    models = {Path(p).name: RewardModel.load(p) for p in paths}
    results = HERE / "results" / f"fidelity_{a.env.split('-')[0].lower()}.jsonl"
    if not a.report:
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(1)
        done = set()
        if results.exists():
            done = {json.loads(x)["steps"] for x in results.read_text().splitlines() if x}
        ppo = PPO("MlpPolicy", a.env, seed=a.seed, device="cpu", verbose=0)
        trained = 0
        while trained < a.steps:
            ppo.learn(a.every, reset_num_timesteps=False)
            trained += a.every
            if trained in done:
                continue
            eps = rollouts(ppo, a.env, a.episodes, 50_000)
            line = {"env": a.env, "steps": trained, "true": [r for r, _ in eps],
                    "learned": {n: [float(m(o).sum()) for _, o in eps]
                                for n, m in models.items()}}  # fmt: skip
            results.parent.mkdir(parents=True, exist_ok=True)
            with open(results, "a") as f:
                f.write(json.dumps(line) + "\n")
                f.flush()
                os.fsync(f.fileno())
            print(f"{trained} steps: true {np.mean(line['true']):.0f}", flush=True)
    report(results, a.env)


def report(results: Path, env_id: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gym_drex.training.report import pearson, spearman

    rows = [json.loads(x) for x in results.read_text().splitlines() if x.strip()]
    names = sorted(rows[0]["learned"])
    true = np.array([t for r in rows for t in r["true"]])
    steps = np.array([r["steps"] for r in rows for _ in r["true"]])
    lines = ["| reward model | episodes | true return range | Pearson r | Spearman |",
             "|---|---:|---|---:|---:|"]  # fmt: skip
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4), squeeze=False)
    for ax, n in zip(axes[0], names, strict=True):
        learned = np.array([v for r in rows for v in r["learned"][n]])
        lines.append(f"| {n} | {len(true)} | {true.min():.0f} to {true.max():.0f} | "
                     f"{pearson(learned, true):.3f} | {spearman(learned, true):.3f} |")  # fmt: skip
        sc = ax.scatter(true, learned, c=steps, cmap="viridis", s=18)
        ax.set_xlabel("true return")
        ax.set_ylabel("learned return")
        ax.set_title(f"{n}: r = {pearson(learned, true):.3f}")
        fig.colorbar(sc, ax=ax, label="oracle PPO steps")
    fig.suptitle(f"{env_id}: oracle PPO snapshots, learned vs true return")
    fig.tight_layout()
    png = results.with_suffix(".png")
    fig.savefig(png, dpi=90)
    print("\n".join(lines))
    print(f"plot: {png}")


if __name__ == "__main__":
    main()
