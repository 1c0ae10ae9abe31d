"""After the four stages: what a fit writes about itself (card.json, report.json).

* card.json is the model's identity, read by the runtime: the env it rewards (id,
  kwargs, spaces, time limit), the reward convention, the offset and its rule, the
  config that made it, the seed, headline metrics, the PPO settings ``gym-drex train``
  uses for it (``train``, :mod:`gym_drex.fit.kinds`) and the sha256 of model.onnx. Its
  schema is :mod:`gym_drex._format`'s.
* report.json is for people and benchmarks: time per stage, the stages' losses and
  accuracies, the held-out correlation with the true return (per noise level too),
  what the reward pays for doing nothing (``idle``), the ONNX parity, the offset's
  figures, the warnings the fit gave, and the library versions a bit-for-bit rerun
  needs.

The true reward is read here, for the correlations, for the first and only time;
nothing computed here feeds back into the model. The ``idle`` figures read no true
reward. Both files are strict JSON (NaN becomes null).
"""

from __future__ import annotations

import hashlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gym_drex._format import space_to_json
from gym_drex.demos import Demonstrations
from gym_drex.fit.config import FitConfig
from gym_drex.fit.kinds import train_settings
from gym_drex.fit.preferences import SnippetBank, _flat_actions
from gym_drex.fit.report import fidelity, idle_scores, library_versions
from gym_drex.fit.reward_net import RewardEnsemble
from gym_drex.fit.rollouts import Rollout, env_spec

__all__: list[str] = []  # the pipeline's helpers; the files' contents are the interface


def _metadata(
    model_id: str, env_id: str, env_kwargs: dict[str, Any], obs_space: gym.Space,
    act_space: gym.Space, bank: SnippetBank, uses_action: bool,
) -> dict[str, Any]:  # fmt: skip
    """The gym-drex metadata written into model.onnx (:data:`gym_drex._format.META_KEYS`)."""
    act_dim = 0 if bank.acts is None else int(bank.acts.shape[-1])
    return {
        "id": model_id,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "obs_space": space_to_json(obs_space),
        "act_space": space_to_json(act_space),
        "obs_dim": str(bank.obs.shape[-1]),
        "act_dim": str(act_dim),
        "uses_action": "true" if uses_action else "false",
        "reward_convention": "next_obs",
        "gym_drex_version": _version(),
    }


def _fidelity(
    reward: RewardEnsemble, rollouts: list[Rollout], uses_action: bool, act_space=None
) -> dict[str, Any]:
    """:func:`~gym_drex.fit.report.fidelity` of the learned returns of ``rollouts``,
    with the arrays the plot reads (``learned``, ``true``, ``levels``)."""
    if not rollouts:
        nan = float("nan")
        return {"pearson": nan, "spearman": nan, "n_trajectories": 0, "per_level": [],
                "learned": np.zeros(0), "true": np.zeros(0), "levels": np.zeros(0)}  # fmt: skip
    learned = []
    with torch.no_grad():
        for r in rollouts:
            n = len(r.acts)
            o = torch.as_tensor(r.obs[1 : n + 1])
            a = torch.as_tensor(_flat_actions(act_space, r.acts[:n])) if uses_action else None
            learned.append(float(reward(o, a).sum()))
    learned = np.array(learned)
    true = np.array([r.true_return for r in rollouts])
    levels = np.array([r.level for r in rollouts])
    out = fidelity(learned, true, levels)
    out.update(learned=learned, true=true, levels=levels)
    return out


def _idle(
    reward: RewardEnsemble, env_id: str, env_kwargs: dict[str, Any], demos: Demonstrations,
    uses_action: bool, seed: int,
) -> dict[str, Any] | None:  # fmt: skip
    """:func:`~gym_drex.fit.report.idle_scores` of the torch reward, in the env with its
    own termination, reset with the fit's seed."""

    def predict(obs: np.ndarray, act: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            a = None if act is None else torch.as_tensor(act)
            return reward(torch.as_tensor(obs), a).double().numpy()

    demo_obs, demo_acts = demos.scored_steps()
    env = gym.make(env_id, **env_kwargs)
    try:
        return idle_scores(predict, env, demo_obs, demo_acts, uses_action=uses_action, seed=seed)
    finally:
        env.close()


def _stage_summary(bc: Any, train_pairs: Any, val_pairs: Any, learned: Any,
                   offset: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """The report's figures of the stages (BC, pairs, reward learning, offset)."""
    return {
        "bc": {"train_loss": bc.train_loss, "val_loss": bc.val_loss, "epochs": bc.epochs},
        "pairs": {"train": len(train_pairs), "val": len(val_pairs)},
        "pair_accuracy": {"train": learned.train_accuracy, "val": learned.val_accuracy},
        "reward": {"val_loss": learned.val_loss, "epochs": learned.epochs,
                   "history": learned.history},
        "offset": offset,
    }  # fmt: skip


def _report(
    *, model_id: str, env_id: str, config: FitConfig, times: dict[str, float],
    stages: dict[str, Any], held_out: dict[str, Any], train_fid: dict[str, Any],
    rollouts: list[Rollout], idle: dict[str, Any] | None, parity: float,
    reward_offset: float, demo_returns: list[float] | None, warnings: list[str],
) -> dict[str, Any]:  # fmt: skip
    """The contents of report.json (see the module docstring)."""
    return _clean({
        "model_id": model_id,
        "env_id": env_id,
        "times_s": {k: round(v, 3) for k, v in times.items()},
        **{k: stages[k] for k in ("bc", "pairs", "pair_accuracy", "reward")},
        "held_out": {k: held_out[k] for k in ("pearson", "spearman", "n_trajectories",
                                              "per_level")},
        "train_rollouts": {k: train_fid[k] for k in ("pearson", "spearman", "n_trajectories")},
        "rollout_lengths": {"mean": float(np.mean([r.length for r in rollouts])),
                            "min": int(min(r.length for r in rollouts)),
                            # rollouts that ran past the env's termination (offset)
                            "ended": sum(r.ended is not None for r in rollouts)},
        "idle": idle,
        "onnx_parity_max_abs_diff": parity,
        "reward_offset": reward_offset,
        "offset": stages["offset"],
        "warnings": warnings,
        "demo_returns": demo_returns,
        "config": config.to_dict(),
        "versions": library_versions("onnx", "onnxruntime"),
    })  # fmt: skip


def _card(
    *, meta: dict[str, Any], config: FitConfig, report: dict[str, Any], data: bytes,
    command: str | None,
) -> dict[str, Any]:  # fmt: skip
    """The contents of card.json, from the ONNX ``meta``, the ``report`` and the
    serialised model ``data`` (hashed)."""
    demo_returns = report["demo_returns"]
    card = {
        "schema_version": 1,
        "id": meta["id"],
        "env_id": meta["env_id"],
        "env_kwargs": meta["env_kwargs"],
        # the base env's registered time limit, which the DREX id carries; read by
        # registration so that a module:EnvId base needs no import at `import gym_drex`
        "max_episode_steps": env_spec(meta["env_id"]).max_episode_steps,
        "obs_space": meta["obs_space"],
        "act_space": meta["act_space"],
        "uses_action": config.use_action,
        "reward_convention": "next_obs",
        "reward_offset": report["reward_offset"],
        "reward_offset_rule": report["offset"]["rule"],
        "fit_config": config.to_dict(),
        "seed": config.seed,
        "metrics": {
            "pair_accuracy": report["pair_accuracy"]["val"],
            "pair_accuracy_train": report["pair_accuracy"]["train"],
            "pearson": report["held_out"]["pearson"],
            "spearman": report["held_out"]["spearman"],
            "bc_val_loss": report["bc"]["val_loss"],
            "demo_returns": demo_returns,
            "demo_mean_return": None if demo_returns is None else float(np.mean(demo_returns)),
        },
        "fit_time_s": round(report["times_s"]["total"], 1),
        "gym_drex_version": _version(),
        # the PPO settings `gym-drex train` uses for this model (gym_drex.fit.kinds)
        "train": train_settings(meta["env_id"], still_pose=config.still_pose),
    }
    if command:
        card["command"] = command
    card["sha256"] = hashlib.sha256(data).hexdigest()
    return _clean(card)


def _clean(obj: Any) -> Any:
    """NaN -> None and numpy scalars -> Python, so the JSON is strict."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _version() -> str:
    from gym_drex import __version__

    return __version__
