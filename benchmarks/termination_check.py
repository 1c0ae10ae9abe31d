"""Should a DREX env for an env that terminates keep the base env's termination?

PPO (the same settings as ``gym-drex train``) on ``DREX-Hopper-v0`` with
``terminate_when_unhealthy`` True (the base env's default) and False (fixed
horizon, as in the reward's rollouts), scored on the standard Hopper-v5 with its
standard termination and true reward. One JSON line per finished run goes to
``benchmarks/results/termination.jsonl``; a rerun skips finished runs.

    python benchmarks/termination_check.py [--timesteps 300000] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from results_io import append_row, read_rows  # this folder's results-file helpers

RESULTS = Path(__file__).resolve().parent / "results" / "termination.jsonl"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--id", default="DREX-Hopper-v0")
    ap.add_argument("--timesteps", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    a = ap.parse_args()

    from gym_drex.training.rl import resolve_target, train_policy

    done = {r["key"] for r in read_rows(RESULTS)}
    for seed in a.seeds:
        for terminate in (True, False):
            key = f"{a.id}/terminate={terminate}/seed{seed}/{a.timesteps}"
            if key in done:
                continue
            kwargs = {"terminate_when_unhealthy": terminate}
            target = resolve_target(a.id, env_kwargs=kwargs)
            rec = train_policy(target, timesteps=a.timesteps, seed=seed, eval_episodes=10)
            line = {"key": key, "id": a.id, "terminate_when_unhealthy": terminate, "seed": seed,
                    "timesteps": a.timesteps, "true_mean": rec["eval"]["true_mean"],
                    "true_std": rec["eval"]["true_std"], "lengths": rec["eval"]["lengths"],
                    "train_s": rec["times_s"]["train"], "record": rec}  # fmt: skip
            append_row(RESULTS, line)
            mean, std = line["true_mean"], line["true_std"]
            print(f"{key}: true return {mean:.1f} +- {std:.1f}", flush=True)


if __name__ == "__main__":
    main()
