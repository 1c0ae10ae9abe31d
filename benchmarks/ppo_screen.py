"""Short PPO runs on candidate reward models, to see what PPO does with each reward.

The fidelity check (``fidelity_beyond_demos.py``) scores other policies' episodes, so
it cannot see the states PPO seeks out on a learned reward. This screen trains PPO on
each model for ``--timesteps`` (SB3 defaults plus VecNormalize, one env, seeded) and
evaluates every ``--eval-every`` steps: deterministic episodes of the standard env,
their true return and learned return per step, and how far the visited states lie
from the data the reward was fit on (the largest |z| of a standardised observation
feature, with the reward model's own standardisation).

One JSON line per (model, seed, evaluation step) is appended to ``--out``; a rerun
skips what is there, so a stopped screen resumes. It is a screen, not a result:
Table 2 comes from ``gym-drex bench`` with the zoo settings and 1M steps.

The true reward is only read to evaluate; nothing here trains a reward model.

    python benchmarks/ppo_screen.py --timesteps 300000 --eval-every 100000 \\
        -o benchmarks/results/ppo_screen.jsonl models/halfcheetah runs/cand/x
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from results_io import append_row, model_sha256, onnx_file, read_rows  # this folder's helpers


def _standardisation(model_path: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean and std of the first member's input standardisation, if the graph has one."""
    import onnx
    from onnx import numpy_helper

    inits = {i.name: numpy_helper.to_array(i)
             for i in onnx.load(str(onnx_file(model_path))).graph.initializer}
    if "m0_mean" not in inits:
        return None
    return inits["m0_mean"], inits["m0_std"]


def _episodes(model, venv, env_id: str, reward, stats, episodes: int, seed: int) -> dict:
    from fidelity_beyond_demos import play  # the sibling script's episode player

    eps = play(model, venv, env_id, episodes, seed)
    true = [e["true"] for e in eps]
    learned = [float(reward(e["obs"], e["act"] if reward.uses_action else None).mean())
               for e in eps]  # fmt: skip
    lengths = [len(e["obs"]) for e in eps]
    zmax, zarg = [], []
    if stats is not None:
        for e in eps:
            z = np.abs((e["obs"] - stats[0]) / stats[1]).max(0)
            zmax.append(float(z.max()))
            zarg.append(int(z.argmax()))
    return {
        "true_returns": true, "true_mean": float(np.mean(true)),
        "learned_per_step": learned, "lengths": lengths,
        "max_abs_z": zmax, "max_abs_z_feature": zarg,
    }  # fmt: skip


def screen(model_path: str, seed: int, a: argparse.Namespace, done: set) -> None:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from gym_drex.bench.train import resolve_target
    from gym_drex.reward_model import RewardModel

    torch.set_num_threads(1)
    steps = list(range(a.eval_every, a.timesteps + 1, a.eval_every))
    if all((model_path, seed, s) in done for s in steps):
        return
    target = resolve_target(model_path, env=a.env)
    reward = RewardModel.load(model_path)
    stats = _standardisation(model_path)
    sha = model_sha256(model_path)
    fit_config = (reward.card or {}).get("fit_config")
    venv = VecNormalize(make_vec_env(target.make, n_envs=1, seed=seed))
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    for step in steps:
        model.learn(a.eval_every, reset_num_timesteps=False)
        if (model_path, seed, step) in done:
            continue  # PPO is seeded: the same run, evaluated before
        ev = _episodes(model, venv, target.base_env_id, reward, stats, a.episodes, 10_000 + seed)
        row = {"model": model_path, "model_sha256": sha, "fit_config": fit_config,
               "env_id": target.base_env_id, "seed": seed,
               "timesteps": step, "wall_s": round(time.perf_counter() - t0, 1),
               "ppo": "stable-baselines3 defaults + VecNormalize", **ev}  # fmt: skip
        append_row(a.out, row)
        print(f"{model_path} seed {seed} @ {step}: true {ev['true_mean']:.1f}, learned/step "
              f"{np.mean(ev['learned_per_step']):.3f}, max|z| {ev['max_abs_z']}", flush=True)
    venv.close()


def table(path: str) -> str:
    """The screen's results as a markdown table: one row per (model, seed), one column
    per evaluation step, each cell "true return (learned reward per step)"."""
    rows = read_rows(path)
    steps = sorted({r["timesteps"] for r in rows})
    runs: dict[tuple, dict] = {}
    for r in rows:
        runs.setdefault((r["model"], r["seed"]), {})[r["timesteps"]] = r
    out = ["| reward model | PPO seed | " + " | ".join(f"{s // 1000}k" for s in steps) + " |",
           "|---|---:|" + "---:|" * len(steps)]  # fmt: skip
    for (model, seed), by_step in runs.items():
        cells = [f"{by_step[s]['true_mean']:.0f} ({np.mean(by_step[s]['learned_per_step']):.2f})"
                 if s in by_step else "" for s in steps]  # fmt: skip
        sha = next(iter(by_step.values())).get("model_sha256", "")[:8]
        out.append(f"| `{model}` {sha} | {seed} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="*", help="reward model folders")
    p.add_argument("--table", action="store_true", help="print --out as markdown and exit")
    p.add_argument("--env", default=None, help="base env, if a model records none")
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--eval-every", type=int, default=100_000)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seeds", default="0", help="comma-separated PPO seeds")
    p.add_argument("-o", "--out", default="benchmarks/results/ppo_screen.jsonl")
    a = p.parse_args()
    if a.table:
        print(table(a.out))
        return
    if not a.models:
        p.error("give at least one reward model folder (or --table)")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    done = {(r["model"], r["seed"], r["timesteps"]) for r in read_rows(a.out)}
    for model_path in a.models:
        for seed in (int(s) for s in a.seeds.split(",")):
            screen(model_path, seed, a, done)


if __name__ == "__main__":
    main()
