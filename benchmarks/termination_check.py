"""Should a DREX env for an env that terminates keep the base env's termination?

PPO (the same settings as ``gym-drex train``) on ``DREX-Hopper-v0`` with
``terminate_when_unhealthy`` True (the base env's default) and False (fixed
horizon, as in the reward's rollouts), scored on the standard Hopper-v5 with its
standard termination and true reward. One JSON line per finished run goes to
``benchmarks/results/termination.jsonl``; a rerun skips finished runs. A run is
keyed by the reward model's sha256 and the PPO settings too, so after the bundled
model changes the same command runs again instead of reusing the old model's rows.

    python benchmarks/termination_check.py [--timesteps 300000] [--seeds 0 1] [--ppo sb3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from results_io import append_row, model_sha256, read_rows  # this folder's helpers

RESULTS = Path(__file__).resolve().parent / "results" / "termination.jsonl"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--id", default="DREX-Hopper-v0")
    ap.add_argument("--timesteps", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--ppo", choices=["zoo", "sb3"], default="zoo",
                    help="PPO settings, as `gym-drex train --ppo`")  # fmt: skip
    a = ap.parse_args()

    from gym_drex.bench.train import resolve_target, train_policy

    # Rows written before the key held the model's sha (the 2x256 MLP Hopper reward of
    # 0.1.0) keep their old keys and never match a new one.
    done = {r["key"] for r in read_rows(RESULTS)}
    for seed in a.seeds:
        for terminate in (True, False):
            kwargs = {"terminate_when_unhealthy": terminate}
            target = resolve_target(a.id, env_kwargs=kwargs)
            sha = model_sha256(target.reward_model)
            key = f"{a.id}/{sha[:8]}/{a.ppo}/terminate={terminate}/seed{seed}/{a.timesteps}"
            if key in done:
                continue
            rec = train_policy(target, timesteps=a.timesteps, seed=seed, eval_episodes=10,
                               ppo=a.ppo)  # fmt: skip
            line = {"key": key, "id": a.id, "model_sha256": sha, "ppo": a.ppo,
                    "terminate_when_unhealthy": terminate, "seed": seed,
                    "timesteps": a.timesteps, "true_mean": rec["eval"]["true_mean"],
                    "true_std": rec["eval"]["true_std"], "lengths": rec["eval"]["lengths"],
                    "train_s": rec["times_s"]["train"], "record": rec}  # fmt: skip
            append_row(RESULTS, line)
            mean, std = line["true_mean"], line["true_std"]
            print(f"{key}: true return {mean:.1f} +- {std:.1f}", flush=True)


if __name__ == "__main__":
    main()
