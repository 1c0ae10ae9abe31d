"""PPO on a learned reward, evaluated on the true one (``gym-drex train``).

Every variant (improved, baseline, oracle) trains with the same PPO settings for an
env (:mod:`gym_drex.bench.ppo_settings`: the RL Zoo's tuned ones, or SB3's defaults
plus VecNormalize). The policy is evaluated on the standard base env, with its
standard termination, on the true reward; the learned return of the same episodes is
recorded beside it (:mod:`gym_drex.bench.scoring`).

``ppo_tries=K`` (K > 1) trains K whole PPO runs and keeps one, chosen by the learned
reward alone: each run keeps its best policy by the training reward (checked every
:data:`~gym_drex.bench.scoring.SELECT_EVERY` steps), that policy is rescored on fresh
starts, and the run with the best rescore is the result. This is the train half of
the Hopper recipe (benchmarks/RESULTS.md). No true reward trains or chooses anything.

The pieces live beside this module: :mod:`~gym_drex.bench.target` (what PPO trains
on), :mod:`~gym_drex.bench.scoring` (evaluation and selection),
:mod:`~gym_drex.bench.policy_files` (saved policies). Their public names are
importable from here too.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gym_drex._format import atomic_write
from gym_drex.bench import scoring
from gym_drex.bench._workers import init_local_worker
from gym_drex.bench.policy_files import (
    TrainedPolicy,
    load_trained_policy,
    policy_paths,
    save_trained,
)
from gym_drex.bench.ppo_settings import check_ppo_overrides, ppo_hyperparams
from gym_drex.bench.scoring import EVAL_SEED, evaluate_policy, selection_callback
from gym_drex.bench.target import (
    Target,
    card_summary,
    check_eval_env,
    resolve_target,
    train_defaults,
)
from gym_drex.fit._mujoco import mujoco_warnings_once
from gym_drex.fit.report import library_versions

__all__ = [
    "train_policy", "resolve_target", "Target", "ppo_hyperparams", "check_ppo_overrides",
    "evaluate_policy", "load_trained_policy", "TrainedPolicy", "policy_paths",
    "check_positive_int", "PPO_SEED_STRIDE", "train_defaults",
]  # fmt: skip

#: Seed step between the PPO runs of ``train_policy(ppo_tries=K)``: run i is seeded
#: ``seed + 1000 i``, so grid seeds below 1000 never share a run.
PPO_SEED_STRIDE = 1000


def check_positive_int(value: Any, name: str) -> int:
    """``value`` if it is a positive integer (not a bool), else a ValueError naming it.

    Example:
        >>> check_positive_int(2, "workers")
        2
        >>> check_positive_int(0, "workers")
        Traceback (most recent call last):
        ...
        ValueError: `workers` should be a positive integer. Received 0
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"`{name}` should be a positive integer. Received {value!r}")
    return value


@mujoco_warnings_once()
def train_policy(
    target: Target,
    *,
    timesteps: int | None = None,
    seed: int = 0,
    eval_episodes: int = 10,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    save_policy: str | os.PathLike | None = None,
    ppo: str | None = None,
    ppo_kwargs: dict[str, Any] | None = None,
    ppo_tries: int | None = None,
    workers: int = 1,
    env_modules: tuple[str, ...] | list[str] = (),
) -> dict[str, Any]:
    """Train SB3 PPO on ``target`` and evaluate it on the true reward.

    ``timesteps``, ``ppo`` and ``ppo_tries`` left None come from
    :func:`~gym_drex.bench.target.train_defaults`: the model card's ``"train"`` entry
    (the settings its evidence was measured with), else the base env's kind; the
    record's ``train_settings`` says what ran and where it came from.

    ``ppo`` picks the settings (``"zoo"`` or ``"sb3"``) and ``ppo_kwargs`` overrides
    single PPO arguments on top (see :func:`ppo_hyperparams`; for quick runs and
    tests); the record's ``ppo`` entry has what ran.

    ``ppo_tries = K`` (1 by default) trains K whole PPO runs, seeded ``seed``,
    ``seed + 1000``, ..., each with the selection of
    :func:`~gym_drex.bench.scoring.selection_callback` (the policy that scores best on
    the training reward is kept, and rescored on fresh starts), and returns the record
    of the run whose rescore is best (ties keep the earlier run). No true reward is
    read to choose (the oracle's training reward is the true one). Every run is scored
    on the same episodes (selection, rescoring and evaluation seeded from ``seed``).
    The record's ``eval`` is the kept run's final policy, ``eval_selected`` its kept
    policy, ``selection`` the choice; ``ppo_tries["tried"]`` has every run's scores
    and true returns, computed after the choice and never read by it. ``times_s``
    sums the runs (the selection's episodes are in ``times_s["selection"]``, outside
    ``times_s["train"]``). ``workers`` runs that many at once (at most ``ppo_tries``),
    each in its own process, which imports ``env_modules`` first (envs registered by
    a module; ids registered in this process by other means are not seen there).

    ``save_policy`` writes the final policy there, the kept one beside it, and the
    observation statistics of each where PPO normalised them (see :func:`policy_paths`;
    :func:`load_trained_policy` reads them back); the record's ``saved`` lists the files.

    Returns the JSON record (also written atomically to ``out`` when given): config,
    PPO settings and their source, true and learned returns, timings, versions.

    Example:
        >>> tiny = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}  # a 64-step run
        >>> rec = train_policy(resolve_target("Pendulum-v1"), timesteps=64, eval_episodes=1,
        ...                    ppo="sb3", ppo_kwargs=tiny)
        >>> rec["eval"]["episodes"], rec["ppo"]["overrides"]["n_steps"], rec["ppo"]["normalize"]
        (1, 64, {'norm_obs': True, 'norm_reward': True})
    """
    if not isinstance(target, Target):
        raise TypeError(f"`target` should be a Target, e.g. resolve_target({target!r}). "
                        f"Received {type(target).__name__} {target!r}")  # fmt: skip
    asked = {"timesteps": timesteps, "ppo": ppo, "ppo_tries": ppo_tries}
    defaults = train_defaults(target)
    timesteps, ppo, ppo_tries = (defaults[k] if v is None else v for k, v in asked.items())
    check_positive_int(timesteps, "timesteps")
    check_positive_int(eval_episodes, "eval_episodes")
    check_positive_int(ppo_tries, "ppo_tries")
    check_positive_int(workers, "workers")
    if isinstance(env_modules, str):
        raise TypeError(f"`env_modules` should be a list of module names. Received the "
                        f"string {env_modules!r}; pass [{env_modules!r}]")  # fmt: skip
    check_eval_env(target)
    ppo_hyperparams(target.base_env_id, ppo, ppo_kwargs)  # bad settings fail before any run
    run = {"target": target, "timesteps": timesteps, "score_seed": seed,
           "eval_episodes": eval_episodes, "ppo": ppo, "ppo_kwargs": ppo_kwargs}  # fmt: skip
    if ppo_tries == 1:
        record = _train_run(seed=seed, progress=progress, save_policy=save_policy, **run)
    else:
        record = _train_tries(run, seed, ppo_tries, workers, tuple(env_modules), save_policy,
                              progress)  # fmt: skip
    given = [k for k, v in asked.items() if v is not None]
    record["train_settings"] = {
        "timesteps": timesteps, "ppo": ppo, "ppo_tries": ppo_tries,
        "from": defaults["from"] + (f", with {', '.join(given)} given" if given else ""),
    }  # fmt: skip
    if out is not None:
        with atomic_write(out, "w") as f:
            json.dump(record, f, indent=2)
            f.write("\n")
    return record


def _train_tries(run: dict[str, Any], seed: int, k: int, workers: int,
                 env_modules: tuple[str, ...], save_policy,
                 progress: bool) -> dict[str, Any]:  # fmt: skip
    """``k`` PPO runs with selection (see :func:`train_policy`'s ``ppo_tries``); the
    record of the one whose kept policy rescores best on the training reward."""
    import tempfile

    seeds = [seed + PPO_SEED_STRIDE * i for i in range(k)]
    dest = None if save_policy is None else policy_paths(save_policy)
    # Each run saves into a temporary folder beside the destination, so the kept
    # run's files are renamed into place (atomic on one file system) and the others go.
    tmp_parent = None if dest is None else dest["final"].parent
    if tmp_parent is not None:
        tmp_parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".gym-drex-ppo-tries-", dir=tmp_parent) as tmp:
        saves = [None if dest is None else str(Path(tmp) / f"try{i}.zip") for i in range(k)]
        runs = [dict(run, seed=s, save_policy=p, select=True)
                for s, p in zip(seeds, saves, strict=True)]
        if workers == 1:
            records = [_train_run(progress=progress, **r) for r in runs]
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            with cf.ProcessPoolExecutor(min(workers, k), mp_context=mp.get_context("spawn"),
                                        initializer=_init_try_worker,
                                        initargs=(env_modules, os.getpid())) as pool:  # fmt: skip
                records = [f.result() for f in [pool.submit(_train_run, **r) for r in runs]]
        scores = [r["selection"]["rescore"]["mean"] for r in records]
        kept = max(range(k), key=lambda i: (scores[i], -i))  # ties keep the earlier run
        record = dict(records[kept])
        if dest is not None:
            record["saved"] = _move_saved(records[kept]["saved"], dest)
    record["seed"] = seed
    record["times_s"] = {key: round(sum(r["times_s"][key] for r in records), 2)
                         for key in record["times_s"]}  # fmt: skip
    record["ppo_tries"] = {
        "rule": "highest rescore on the training reward of each run's kept policy "
                f"({scoring.RESCORE_EPISODES} episodes from starts no check used)",
        "kept_seed": seeds[kept],
        "tried": [_tried(s, r) for s, r in zip(seeds, records, strict=True)],
    }  # fmt: skip
    return record


def _tried(seed: int, r: dict[str, Any]) -> dict[str, Any]:
    """One run's entry in ``ppo_tries["tried"]``; its true returns are recorded after
    the choice, for the record, and never read by it."""
    learned = r["eval_selected"]["learned_returns"]
    return {"seed": seed, "score": r["selection"]["best_mean"],
            "rescore": r["selection"]["rescore"]["mean"],
            "best_step": r["selection"]["best_step"], "train_s": r["times_s"]["train"],
            "true_mean": r["eval"]["true_mean"],
            "true_mean_selected": r["eval_selected"]["true_mean"],
            "learned_mean_selected": None if learned is None
            else round(float(np.mean(learned)), 4)}  # fmt: skip


def _move_saved(saved: dict[str, str], dest: dict[str, Path]) -> dict[str, str]:
    """Rename the kept run's files into place; an older run's statistics that this
    run has no counterpart of are removed (they would pair with the wrong policy)."""
    for key, f in saved.items():
        os.replace(f, dest[key])
    for key in ("final_obs_norm", "selected_obs_norm"):
        if key not in saved:
            dest[key].unlink(missing_ok=True)
    return {key: str(dest[key]) for key in saved}


def _init_try_worker(modules: tuple[str, ...], parent: int) -> None:
    import importlib
    import warnings

    from gym_drex.fit._mujoco import MujocoWarning

    init_local_worker(parent)  # one torch thread; a killed parent leaves no run going
    # The parent made the same envs before the pool (the evaluation check) and showed
    # MuJoCo's warnings once; each worker would show them again. This hides a
    # MuJoCo warning raised only during training too: workers=1 shows those.
    warnings.simplefilter("ignore", MujocoWarning)
    for name in modules:
        importlib.import_module(name)


@mujoco_warnings_once()
def _train_run(
    target: Target, *, timesteps: int, seed: int, score_seed: int, eval_episodes: int,
    ppo: str, ppo_kwargs: dict[str, Any] | None, select: bool = False,
    progress: bool = False, save_policy=None,
) -> dict[str, Any]:  # fmt: skip
    """One PPO run seeded ``seed``, with the selection when ``select``; its selection
    and evaluation episodes are seeded from ``score_seed`` (the same for every run of
    ``ppo_tries``)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    kwargs, info = ppo_hyperparams(target.base_env_id, ppo, ppo_kwargs)
    t0 = time.perf_counter()
    venv = make_vec_env(target.make, n_envs=info["n_envs"], seed=seed)
    if info["normalize"]:
        venv = VecNormalize(venv, gamma=kwargs.get("gamma", 0.99), **info["normalize"])
    dict_obs = isinstance(venv.observation_space, gym.spaces.Dict)
    info["policy"] = "MultiInputPolicy" if dict_obs else "MlpPolicy"
    model = PPO(info["policy"], venv, seed=seed, device="cpu", verbose=0, **kwargs)
    paths = None if save_policy is None else policy_paths(save_policy)
    keep = selection_callback(target, score_seed, venv) if select else None
    try:  # the envs are closed however the run ends
        model.learn(total_timesteps=timesteps, progress_bar=progress, callback=keep)
        if keep is not None:
            keep.finish()
        t_train = time.perf_counter() - t0 - (keep.seconds if keep is not None else 0.0)
        normalizer = venv if isinstance(venv, VecNormalize) else None
        if normalizer is not None:
            normalizer.training = False
        t1 = time.perf_counter()
        ev = _evaluate(model, normalizer, target, eval_episodes, score_seed)
        t_eval = time.perf_counter() - t1
        saved = {} if paths is None else save_trained(model, normalizer, paths, "final")
        selected = None
        if keep is not None:
            keep.restore_best()
            keep.rescore()
            selected = _evaluate(model, normalizer, target, eval_episodes, score_seed)
            if paths is not None:
                saved.update(save_trained(model, normalizer, paths, "selected"))
    finally:
        if keep is not None:
            keep.close()
        venv.close()
    return {
        "kind": "train",
        "variant": target.variant,
        "target": target.train_env_id,
        "env_id": target.base_env_id,
        "env_kwargs": target.env_kwargs,
        "reward_model": target.reward_model,
        "reward_card": card_summary(target.reward_model),
        "seed": seed,
        "timesteps": timesteps,
        "ppo": info,
        "eval": ev,
        **({} if keep is None else {"selection": keep.summary(), "eval_selected": selected}),
        "times_s": {"train": round(t_train, 2), "eval": round(t_eval, 2),
                    **({} if keep is None else {"selection": round(keep.seconds, 2)})},
        "steps_per_s": round(timesteps / t_train, 1),
        "versions": library_versions("stable_baselines3"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        **({"saved": saved} if saved else {}),
    }


def _evaluate(model, normalizer, target: Target, episodes: int, score_seed: int) -> dict:
    return evaluate_policy(model, normalizer, target.base_env_id, episodes=episodes,
                           seed=EVAL_SEED + score_seed,
                           reward_model=target.reward_model)  # fmt: skip
