"""Where a default-path cell's time goes: PPO's environment steps against its gradient
steps, for each PPO setting `gym-drex train` offers, and the fit's phases.

A cell is fit + 1M PPO steps + evaluation. This script times a short PPO run (the split
is per step, so it scales to 1M) on a bundled learned reward through the public
`DREX-<Env>-v0` id, with the settings `gym-drex train --ppo zoo|sb3` would use:

- ``collect``: the time inside rollout collection (env steps, the learned reward, the
  policy's forward pass, VecNormalize);
- ``update``: the rest of ``model.learn`` (PPO's gradient epochs over the buffer);
- the fit's phases are read from the bundled model's report.json (``times_s``).

Command (about 2 minutes per env and setting, one core):

    python benchmarks/cell_cost.py --envs HalfCheetah Hopper --timesteps 20000

Writes benchmarks/results/cell_cost.json (merged: an env/setting already there is
replaced). No true reward is read: the timings do not depend on it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results" / "cell_cost.json"
CELL_STEPS = 1_000_000


def time_ppo(env: str, ppo: str, timesteps: int, seed: int = 0) -> dict:
    """Time ``timesteps`` steps of PPO on ``DREX-<env>-v0`` with ``ppo`` settings.

    Example (not run: it trains PPO):
        >>> time_ppo("Hopper", "sb3", 4096)["collect_s"] > 0  # doctest: +SKIP
        True
    """
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    import gym_drex  # noqa: F401  (registers the DREX-* ids)
    from gym_drex.bench.train import ppo_hyperparams

    torch.set_num_threads(1)
    env_id = f"DREX-{env}-v0"
    kwargs, info = ppo_hyperparams(gym.spec(env_id).kwargs["base_env_id"], ppo)

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.collect = 0.0
            self._t = 0.0

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.collect += time.perf_counter() - self._t

        def _on_step(self) -> bool:
            return True

    venv = make_vec_env(env_id, n_envs=info["n_envs"], seed=seed)
    if info["normalize"]:
        venv = VecNormalize(venv, gamma=kwargs.get("gamma", 0.99), **info["normalize"])
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    clock = Clock()
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=clock)
    total = time.perf_counter() - t0
    venv.close()
    steps = model.num_timesteps
    per_step = {"collect": clock.collect / steps, "update": (total - clock.collect) / steps}
    return {
        "env": env_id, "ppo": ppo, "ppo_source": info["source"], "timesteps": steps,
        "n_steps": kwargs.get("n_steps", 2048), "batch_size": kwargs.get("batch_size", 64),
        "n_epochs": kwargs.get("n_epochs", 10),
        "collect_s": round(clock.collect, 2), "update_s": round(total - clock.collect, 2),
        "steps_per_s": round(steps / total, 1),
        "minutes_per_1M": {k: round(v * CELL_STEPS / 60, 1) for k, v in per_step.items()},
    }  # fmt: skip


def fit_phases(env: str) -> dict:
    """The bundled model's fit phases, from its report.json.

    Example:
        >>> sorted(fit_phases("Hopper"))[:2]
        ['bc', 'export']
    """
    import gymnasium as gym

    import gym_drex  # noqa: F401

    folder = Path(gym.spec(f"DREX-{env}-v0").kwargs["reward_model"])
    return json.loads((folder / "report.json").read_text())["times_s"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["HalfCheetah", "Hopper"])
    p.add_argument("--ppo", nargs="+", default=["zoo", "sb3"], choices=["zoo", "sb3"])
    p.add_argument("--timesteps", type=int, default=20000)
    args = p.parse_args(argv)
    out = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"runs": []}
    for env in args.envs:
        for ppo in args.ppo:
            row = {**time_ppo(env, ppo, args.timesteps), "fit_s": fit_phases(env)}
            row["machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(),
                              "load_avg_1m": round(os.getloadavg()[0], 2)}
            out["runs"] = [r for r in out["runs"] if (r["env"], r["ppo"]) != (row["env"], ppo)]
            out["runs"].append(row)
            tmp = RESULTS.with_suffix(".tmp")
            tmp.write_text(json.dumps(out, indent=1) + "\n")
            os.replace(tmp, RESULTS)
            print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
