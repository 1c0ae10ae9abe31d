"""What each fit inside an averaged model (``n_fits``) pays for holding the reset pose.

An ``n_fits`` model is one graph whose reward is the mean of K fits (RESULTS.md,
"Averaging fits"). For linear tanh fits the numpy backend folds that graph into one
tanh term per net; this splits the terms back into their fits, adds each fit's own
offset (report.json ``fits``), and prints report.json's ``idle`` figures for every
fit and for the average, computed as the fit computes them
(:func:`gym_drex.fit.report.idle_scores`): the reward of the env's reset pose
(reset seed = the model's seed), the mean reward of the demos' next observations, and
their ratio. No reward but the models' is read.

    python benchmarks/fit_members.py --demos benchmarks/demos/hopper.npz \\
        runs/hopper_fits5_sb3/models/Hopper-v5__improved__ou__seed0
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np


def members(model_dir: str | Path, demos_path: str | Path) -> list[dict]:
    """One row per fit, then one for the average: fit seed and the
    :func:`~gym_drex.fit.report.idle_scores` of its reward (reset pose, demos,
    ratio, as report.json's ``idle``)."""
    from gym_drex import Demonstrations
    from gym_drex._affine import compile_affine
    from gym_drex._format import CARD_FILENAME, MODEL_FILENAME
    from gym_drex.fit.report import idle_scores

    model_dir = Path(model_dir)
    report = json.loads((model_dir / "report.json").read_text())
    fits = report.get("fits")
    if not fits:
        raise SystemExit(f"{model_dir}: report.json has no `fits`; not an n_fits > 1 model")
    card = json.loads((model_dir / CARD_FILENAME).read_text())
    demo_obs, _ = Demonstrations.load(demos_path).scored_steps()
    data = (model_dir / MODEL_FILENAME).read_bytes()
    folded = compile_affine(data, "obs", None, demo_obs.shape[1], 0)
    if folded is None or not folded._g.all() or folded.terms % len(fits):
        raise SystemExit(f"{model_dir}: not a mean of linear tanh fits (needs the improved "
                         "preset's net, reward_hidden empty, output tanh)")  # fmt: skip
    per_fit = folded.terms // len(fits)  # ensemble_size nets per fit

    def fit_reward(k: int, offset: float):
        terms = slice(k * per_fit, (k + 1) * per_fit)

        def reward(obs: np.ndarray, act: None) -> np.ndarray:
            z = np.asarray(obs, np.float64) @ folded._obs_w[:, terms] + folded._c[terms]
            return np.tanh(z).mean(axis=-1) + offset

        return reward

    rewards = [(str(f["seed"]), fit_reward(k, f["offset"]["value"])) for k, f in enumerate(fits)]
    rewards.append(("average", lambda obs, act: folded.batch(obs)))
    rows = []
    env = gym.make(card["env_id"], **card["env_kwargs"])
    try:
        for name, reward in rewards:
            idle = idle_scores(reward, env, demo_obs, seed=card["seed"])
            rows.append({"fit": name, **{k: idle[k] for k in ("reset_pose", "demos", "ratio")}})
    finally:
        env.close()
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="+", help="n_fits model folders")
    ap.add_argument("--demos", required=True, help="the demos.npz the models were fitted on")
    args = ap.parse_args(argv)
    print("| model | fit | reset pose | demos | ratio |")
    print("|---|---|---:|---:|---:|")
    for m in args.models:
        for r in members(m, args.demos):
            print(f"| {m} | {r['fit']} | {r['reset_pose']:.3f} | {r['demos']:.3f} | "
                  f"{r['ratio']:.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
