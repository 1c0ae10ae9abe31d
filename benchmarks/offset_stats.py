"""Where the absorbing offset comes from: per noise level, a fit's raw reward (before
any offset) before and after each rollout's would-be termination, and of the reset
pose held still (standing).

It runs one seeded fit (the same as ``gym-drex fit DEMOS --seed SEED``), then the
fit's first two stages again with the package's public functions (behaviour cloning
and the noisy rollouts, under the fit's torch seed and thread count): the same seed
gives the same rollouts the offset was computed from, which the script checks by
recomputing the absorbing constant. Nothing is written; no true reward is read.

    python benchmarks/offset_stats.py benchmarks/demos/hopper.npz --seed 0
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("demos")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    from gym_drex import Demonstrations, FitConfig, fit
    from gym_drex.fit.bc import train_bc
    from gym_drex.fit.rollouts import noisy_rollouts

    res = fit(a.demos, config=FitConfig(seed=a.seed))
    config = FitConfig.from_dict(res.card["fit_config"])  # noise and offset as they ran
    env_id, env_kwargs = res.card["env_id"], res.card["env_kwargs"]
    demos = Demonstrations.load(a.demos)
    env = gym.make(env_id, **env_kwargs)
    torch.set_num_threads(1)  # as the fit runs its stages
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(config.seed)
    bc = train_bc(*demos.transitions(), env.observation_space, env.action_space, config)
    rollouts, _ = noisy_rollouts(env_id, bc.policy.act, config, env_kwargs)
    shift = res.report["reward_offset"]
    h = config.horizon
    raw = np.stack([res.predict(r.obs[1:]) - shift for r in rollouts])  # R(s'), unshifted
    ended = np.array([h if r.ended is None else r.ended for r in rollouts])
    levels = np.array([r.level for r in rollouts])
    after = np.arange(h)[None] >= ended[:, None]
    print("| noise level | median step of the termination | mean raw reward before it |")
    print("|---|---:|---:|")
    for lv in np.unique(levels):
        k = levels == lv
        print(f"| {lv:.2f} | {np.median(ended[k]):.0f} | {raw[k][~after[k]].mean():.3f} |")
    print(f"| after it, all rollouts ({(ended < h).sum()} of {len(ended)} ended) | | "
          f"{raw[after].mean():.3f} |")  # fmt: skip
    if res.report["offset"]["rule"] == "absorbing":  # the same rollouts as the fit's
        assert abs(-raw[after].mean() - shift) < 1e-4, "the rollouts differ from the fit's"
    o, _ = env.reset(seed=0)
    env.close()
    stand = float(res.predict(o[None].astype(np.float32))[0]) - shift
    print(f"standing (the reset pose held): raw {stand:.3f}; offset {res.report['offset']}")


if __name__ == "__main__":
    main()
