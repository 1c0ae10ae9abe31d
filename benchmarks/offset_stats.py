"""Where the absorbing offset comes from: per noise level, a fit's raw reward (before
any offset) before and after each rollout's would-be termination, and of the reset
pose held still (standing).

It runs one seeded fit (the same as ``gym-drex fit DEMOS --seed SEED``) and reads the
rollouts the offset is computed from. Nothing is written.

    python benchmarks/offset_stats.py benchmarks/demos/hopper.npz --seed 0
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

import gym_drex.fit.pipeline as pipeline
from gym_drex.fit.config import FitConfig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("demos")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    torch.set_num_threads(1)
    real_offset = pipeline._offset

    def report(reward, bank, output, rule, rollouts):
        h = bank.obs.shape[1]
        with torch.no_grad():
            flat = torch.as_tensor(bank.obs.reshape(-1, bank.obs.shape[-1]))
            raw = (reward(flat, None) - reward.offset).numpy().reshape(bank.obs.shape[:2])
        ended = np.array([h if r.ended is None else r.ended for r in rollouts])
        after = np.arange(h)[None] >= ended[:, None]
        print("| noise level | median step of the termination | mean raw reward before it |")
        print("|---|---:|---:|")
        for lv in np.unique(bank.levels):
            k = bank.levels == lv
            print(f"| {lv:.2f} | {np.median(ended[k]):.0f} | {raw[k][~after[k]].mean():.3f} |")
        print(f"| after it, all rollouts ({(ended < h).sum()} of {len(ended)} ended) | | "
              f"{raw[after].mean():.3f} |")  # fmt: skip
        return real_offset(reward, bank, output, rule, rollouts)

    pipeline._offset = report
    res = pipeline.fit(a.demos, config=FitConfig.improved(seed=a.seed))
    env = gym.make(res.report["env_id"])
    o, _ = env.reset(seed=0)
    env.close()
    stand = float(res.predict(o[None].astype(np.float32))[0]) - res.report["reward_offset"]
    print(f"standing (the reset pose held): raw {stand:.3f}; offset {res.report['offset']}")


if __name__ == "__main__":
    main()
