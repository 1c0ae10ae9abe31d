"""What a reward model pays for doing nothing: the env's reset pose held still, and a
zero-action rollout, against the demonstrations' own states, per step.

A reward that scores standing still almost as high as the demonstrator's behaviour
gives PPO an easy optimum in an env that terminates on a fall (Hopper): standing is
safe, and hopping earns little more. No true reward is read.

    python benchmarks/still_pose.py models/hopper
    python benchmarks/still_pose.py --demos benchmarks/demos/hopper.npz \
        runs/table2/models/Hopper-v5__improved__ou__seed*
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym

from gym_drex import RewardModel
from gym_drex.demos import Demonstrations
from gym_drex.fit.report import idle_scores


def still_scores(model_dir: str | Path, demos: str | Path | None = None, steps: int = 200,
                 seed: int = 0) -> dict[str, float]:
    """:func:`gym_drex.fit.report.idle_scores` of a model folder's ONNX reward:
    the reset pose, a zero-action rollout and the demos (``demos``, default the
    folder's own ``demos.npz``), per step, and the ratio reset pose / demos. A fit
    writes the same figures, with its torch reward, to report.json (``idle``).

    Example:
        >>> still_scores("models/hopper")["ratio"] < 0.5  # doctest: +SKIP
        True
    """
    model_dir = Path(model_dir)
    if demos is None and not (model_dir / "demos.npz").is_file():
        raise FileNotFoundError(
            f"{str(model_dir)!r} holds no demos.npz (a fit's output folder does not keep "
            f"its demos); pass the demos the model was fitted on with --demos"
        )
    card = json.loads((model_dir / "card.json").read_text())
    model = RewardModel.load(model_dir)
    demo = Demonstrations.load(demos if demos is not None else model_dir / "demos.npz")
    demo_obs, demo_acts = demo.scored_steps()
    env = gym.make(card["env_id"], **card.get("env_kwargs", {}))
    try:
        return idle_scores(model, env, demo_obs, demo_acts, uses_action=model.uses_action,
                           steps=steps, seed=seed)  # fmt: skip
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", help="reward model folders (with card.json)")
    p.add_argument("--demos", help="demos file (default: each model folder's demos.npz)")
    a = p.parse_args()
    print("| model | reset pose held | zero actions (steps) | demos | reset pose / demos |")
    print("|---|---:|---:|---:|---:|")
    for m in a.models:
        try:
            s = still_scores(m, a.demos)
        except FileNotFoundError as e:
            p.error(str(e))
        print(f"| {m} | {s['reset_pose']:.3f} | {s['zero_action']:.3f} ({s['zero_action_steps']}) "
              f"| {s['demos']:.3f} | {s['ratio']:.2f} |")


if __name__ == "__main__":
    main()
