"""PPO on a learned reward, evaluated on the true one (``gym-drex train``).

Every variant (improved, baseline, oracle) trains with the same PPO settings for
an env: the RL Zoo's tuned hyperparameters for the env's ``-v4`` id, read from the
installed ``rl_zoo3`` package (its ``hyperparams/ppo.yml``), or SB3's defaults plus
VecNormalize where the zoo has no entry. The policy is evaluated on the standard
base env, with its standard termination, on the true reward; the learned return of
the same episodes is recorded beside it.
"""

from __future__ import annotations

import ast
import json
import math
import os
import platform
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gym_drex._format import atomic_write
from gym_drex.fit._mujoco import mujoco_warnings_once
from gym_drex.fit.config import FIT_SEED_STRIDE
from gym_drex.fit.report import library_versions

__all__ = [
    "ppo_hyperparams", "resolve_target", "Target", "train_policy", "evaluate_policy",
    "load_trained_policy", "TrainedPolicy", "policy_paths",
]  # fmt: skip


def _zoo_key(env_id: str) -> str:
    base = env_id.split(":", 1)[-1]
    return re.sub(r"-v5$", "-v4", base)


def _safe_policy_kwargs(text: str) -> dict[str, Any]:
    """Evaluate the zoo's ``policy_kwargs`` string without ``eval``.

    Only ``dict(...)`` calls, literals, lists and ``nn.<Activation>`` names are allowed.
    """
    from torch import nn

    def ev(node: ast.AST) -> Any:
        is_name = isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        if is_name and node.func.id == "dict":
            if node.args:
                raise ValueError("positional arguments")
            return {kw.arg: ev(kw.value) for kw in node.keywords}
        if isinstance(node, ast.Dict):
            return {ev(k): ev(v) for k, v in zip(node.keys, node.values, strict=True)}
        if isinstance(node, (ast.List, ast.Tuple)):
            return [ev(e) for e in node.elts]
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -ev(node.operand)
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id == "nn"
            and isinstance(getattr(nn, node.attr, None), type)
        ):
            return getattr(nn, node.attr)
        raise ValueError(f"unsupported expression {ast.dump(node)[:60]}")

    return ev(ast.parse(text.strip(), mode="eval").body)


def ppo_hyperparams(
    env_id: str, source: str = "zoo", overrides: dict[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """PPO keyword arguments for ``env_id`` and a JSON description of where they came from.

    ``source="sb3"`` asks for SB3's defaults plus VecNormalize whatever the zoo has.
    ``overrides`` (``{"gamma": 0.999}``) replace single PPO arguments on top of either;
    they are constants (finite numbers, booleans or None) and must be hyperparameters
    of ``stable_baselines3.PPO`` (see :func:`check_ppo_overrides`). VecNormalize's
    reward discount follows ``gamma``.
    Returns ``(ppo_kwargs, info)``: ``ppo_kwargs`` go to ``stable_baselines3.PPO``;
    ``info`` has ``source``, ``zoo_key``, ``normalize`` (VecNormalize kwargs or None),
    ``n_envs``, the settings as JSON and, when given, ``overrides``.

    Example:
        >>> kw, info = ppo_hyperparams("HalfCheetah-v5")
        >>> info["zoo_key"], kw["n_steps"], info["normalize"]
        ('HalfCheetah-v4', 512, {'norm_obs': True, 'norm_reward': True})
        >>> ppo_hyperparams("Pendulum-v1")[1]["source"].startswith("rl-zoo3")
        True
        >>> kw, info = ppo_hyperparams("Hopper-v5", "sb3", {"gamma": 0.999})
        >>> kw, info["source"]
        ({'gamma': 0.999}, 'stable-baselines3 defaults + VecNormalize (asked for) + overrides')
    """
    if source not in ("zoo", "sb3"):
        raise ValueError(f"`source` should be 'zoo' or 'sb3'. Received {source!r}")
    overrides = check_ppo_overrides(overrides)
    kwargs, info = _base_hyperparams(env_id, source)
    if overrides:
        kwargs.update(overrides)
        info["settings"] = {**info["settings"], **overrides}
        info["overrides"] = dict(overrides)
        info["source"] += " + overrides"
    return kwargs, info


# PPO arguments that are not hyperparameters: set by train_policy, or not JSON.
_NOT_OVERRIDABLE = {"self", "policy", "env", "seed", "device", "verbose", "tensorboard_log",
                    "_init_setup_model", "policy_kwargs", "rollout_buffer_class",
                    "rollout_buffer_kwargs"}  # fmt: skip


def check_ppo_overrides(overrides: Any, name: str = "overrides") -> dict[str, Any]:
    """``overrides`` checked as PPO hyperparameter overrides (see :func:`ppo_hyperparams`).

    Example:
        >>> check_ppo_overrides({"gamma": 0.999, "n_epochs": 20})
        {'gamma': 0.999, 'n_epochs': 20}
        >>> check_ppo_overrides({"gama": 0.999})
        Traceback (most recent call last):
        ...
        ValueError: `overrides` should name arguments of stable_baselines3.PPO; unknown: ...
    """
    import inspect

    from stable_baselines3 import PPO

    if overrides is None:
        return {}
    if not isinstance(overrides, dict):
        raise ValueError(f"`{name}` should be a table of PPO arguments. Received {overrides!r}")
    params = set(inspect.signature(PPO.__init__).parameters)
    allowed = params - _NOT_OVERRIDABLE
    fixed = sorted(k for k in overrides if k in params and k not in allowed)
    if fixed:
        raise ValueError(f"`{name}` cannot set {fixed}: train_policy sets them (the seed "
                         f"with --seed / seed=), or they are not plain values")  # fmt: skip
    unknown = sorted(k for k in overrides if k not in params)
    if unknown:
        raise ValueError(f"`{name}` should name arguments of stable_baselines3.PPO; "
                         f"unknown: {unknown}; allowed: {sorted(allowed)}")  # fmt: skip
    for k, v in overrides.items():
        ok = v is None or isinstance(v, (bool, int)) or (
            isinstance(v, float) and math.isfinite(v))
        if not ok:
            raise ValueError(f"`{name}` values should be finite numbers, booleans or null "
                             f"(constants, not the zoo's 'lin_...' schedules); "
                             f"{k} is {v!r}")  # fmt: skip
    return dict(overrides)


def _base_hyperparams(env_id: str, source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    import yaml

    key = _zoo_key(env_id)
    if source == "sb3":
        info = {"source": "stable-baselines3 defaults + VecNormalize (asked for)",
                "zoo_key": None, "normalize": {"norm_obs": True, "norm_reward": True},
                "n_envs": 1, "settings": {}}  # fmt: skip
        return {}, info
    try:
        import rl_zoo3

        path = Path(rl_zoo3.__file__).parent / "hyperparams" / "ppo.yml"
        table = yaml.safe_load(path.read_text())
        version = getattr(rl_zoo3, "__version__", "unknown")
    except ImportError:
        table, version = {}, None
    entry = dict(table.get(key) or {})
    if not entry:
        info = {"source": "stable-baselines3 defaults + VecNormalize (no rl-zoo3 entry)",
                "zoo_key": key, "normalize": {"norm_obs": True, "norm_reward": True},
                "n_envs": 1, "settings": {}}  # fmt: skip
        return {}, info
    normalize = entry.pop("normalize", False)
    if isinstance(normalize, str):
        normalize = ast.literal_eval(normalize)
    if normalize is True:
        normalize = {"norm_obs": True, "norm_reward": True}
    n_envs = int(entry.pop("n_envs", 1))
    for drop in ("n_timesteps", "policy", "env_wrapper", "frame_stack", "callback"):
        entry.pop(drop, None)
    settings = dict(entry)
    kwargs = dict(entry)
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = _safe_policy_kwargs(kwargs["policy_kwargs"])
    for name in ("learning_rate", "clip_range"):
        value = kwargs.get(name)
        if isinstance(value, str) and value.startswith("lin_"):
            start = float(value[4:])
            kwargs[name] = lambda progress, s=start: progress * s
    info = {
        "source": f"rl-zoo3 {version} hyperparams/ppo.yml [{key}]",
        "zoo_key": key,
        "normalize": normalize or None,
        "n_envs": n_envs,
        "settings": settings,
    }
    return kwargs, info


@dataclass(frozen=True)
class Target:
    """What PPO trains on: a learned reward over a base env, or the true reward."""

    base_env_id: str
    reward_model: str | None  # a model folder / .onnx; None: the oracle (true reward)
    train_env_id: str  # the id made for training (a DREX id, or the base id)
    env_kwargs: dict
    registered: bool = False  # train_env_id is a registered DREX id

    def make(self) -> gym.Env:
        """The env PPO trains in.

        Example:
            >>> Target("Pendulum-v1", None, "Pendulum-v1", {}).make().spec.id
            'Pendulum-v1'
        """
        if self.reward_model is None or self.registered:
            return gym.make(self.train_env_id, **self.env_kwargs)
        from gym_drex.registration import make_env

        return make_env(self.base_env_id, reward_model=self.reward_model, **self.env_kwargs)

    @property
    def variant(self) -> str:
        """``"oracle"`` for the true reward, else ``"learned"``.

        Example:
            >>> Target("Pendulum-v1", None, "Pendulum-v1", {}).variant
            'oracle'
        """
        return "oracle" if self.reward_model is None else "learned"


def resolve_target(
    target: str, *, env: str | None = None, env_kwargs: dict | None = None
) -> Target:
    """Interpret ``gym-drex train``'s first argument.

    ``target`` is a registered ``DREX-*`` id, a model folder / ``.onnx`` file (its env
    is read from the model, or given by ``env``), or a plain Gymnasium id (the oracle:
    PPO on the true reward).

    Example:
        >>> resolve_target("Pendulum-v1").variant
        'oracle'
    """
    env_kwargs = dict(env_kwargs or {})
    path = Path(target)
    if path.exists():
        from gym_drex.reward_model import RewardModel

        model = RewardModel.load(path)
        base = env or model.env_id
        if not base:
            raise ValueError(f"`env` is needed: {target!r} records no env id")
        card_kwargs = (model.card or {}).get("env_kwargs", {})
        return Target(base, str(path), base, {**card_kwargs, **env_kwargs})
    import gym_drex  # noqa: F401  (registers the DREX ids)

    name = target.split(":", 1)[-1]
    try:
        spec = gym.spec(name) if ":" not in target else gym.spec(target)
    except gym.error.Error as e:
        raise ValueError(f"`target` should be a model folder / .onnx file that exists, or a "
                         f"registered env id. Received {target!r}: no such file, and {e}"
                         ) from None  # fmt: skip
    if env is not None:
        raise ValueError(f"`env` applies to a model folder or .onnx file, whose reward it "
                         f"puts on that env. Received env={env!r} with the env id "
                         f"{target!r}")  # fmt: skip
    if spec.entry_point == "gym_drex.registration:make_registered_env":
        base = spec.kwargs["base_env_id"]
        return Target(base, str(spec.kwargs["reward_model"]), name, env_kwargs, registered=True)
    return Target(spec.id, None, target, env_kwargs)


def _card_summary(reward_model: str | None) -> dict[str, Any] | None:
    """The reward model's id, sha256, fit config and metrics, and the backend that
    computes it (see :mod:`gym_drex.reward_model`), for the train record."""
    if reward_model is None:
        return None
    from gym_drex.reward_model import RewardModel

    model = RewardModel.load(reward_model)
    card = model.card or {}
    keys = ("id", "sha256", "fit_config", "metrics", "gym_drex_version")
    # The backend the env's wrapper uses too (the same default applies to both loads).
    return {**{k: card.get(k) for k in keys}, "backend": model.backend}


def _play(model, obs_normalizer, env: gym.Env, seed: int):
    """One deterministic episode of ``model`` in ``env``: yields ``(next obs, action,
    reward)`` per step. ``obs_normalizer`` is a (frozen or training) VecNormalize or
    None; its statistics are read, never updated."""
    obs, _ = env.reset(seed=seed)
    done = False
    while not done:
        o = obs if obs_normalizer is None else obs_normalizer.normalize_obs(obs)
        action, _ = model.predict(o, deterministic=True)
        obs, r, term, trunc, _ = env.step(action)
        yield obs, action, r
        done = term or trunc


def evaluate_policy(
    model, obs_normalizer, env_id: str, *, episodes: int, seed: int, reward_model=None
) -> dict[str, Any]:
    """Deterministic episodes on the standard base env: true and learned returns.

    ``obs_normalizer`` is the training VecNormalize (frozen) or None.

    Example:
        >>> class Still:  # anything with SB3's predict: here, a zero torque
        ...     def predict(self, obs, deterministic=True):
        ...         return np.zeros(1, np.float32), None
        >>> ev = evaluate_policy(Still(), None, "Pendulum-v1", episodes=2, seed=0)
        >>> ev["episodes"], ev["lengths"], sorted(ev)[-3:]
        (2, [200, 200], ['true_mean', 'true_returns', 'true_std'])
    """
    from gym_drex.reward_model import RewardModel
    from gym_drex.fit.rollouts import flatten_obs

    rm = None if reward_model is None else RewardModel.load(reward_model)
    env = gym.make(env_id)
    true, learned, lengths = [], [], []
    try:
        for ep in range(episodes):
            ret, lret, n = 0.0, 0.0, 0
            for obs, action, r in _play(model, obs_normalizer, env, seed + ep):
                ret += float(r)
                if rm is not None:
                    s = flatten_obs(env.observation_space, obs)[None]
                    a = flatten_obs(env.action_space, action)[None] if rm.uses_action else None
                    lret += float(rm(s, a)[0])
                n += 1
            true.append(ret)
            learned.append(lret)
            lengths.append(n)
    finally:
        env.close()
    return {
        "episodes": episodes,
        "true_returns": true,
        "true_mean": float(np.mean(true)),
        "true_std": float(np.std(true)),
        "learned_returns": learned if rm is not None else None,
        "lengths": lengths,
    }


def _check_eval_env(target: Target) -> None:
    """The policy is scored on the standard ``base_env_id`` (no kwargs): refuse, before
    any training, an env (its kwargs, a model card's included) whose observation or
    action space differs from that env's, since the policy could not act there."""
    kwargs = dict(target.env_kwargs)
    if target.registered:  # the card's kwargs are in the registered spec
        spec_kwargs = gym.spec(target.train_env_id).kwargs
        extra = {k: v for k, v in spec_kwargs.items() if k not in ("base_env_id", "reward_model")}
        kwargs = {**extra, **kwargs}
    trained, standard = target.make(), gym.make(target.base_env_id)
    try:
        for name in ("observation_space", "action_space"):
            a, b = getattr(trained, name), getattr(standard, name)
            if type(a) is not type(b) or gym.spaces.flatdim(a) != gym.spaces.flatdim(b):
                raise ValueError(
                    f"`env_kwargs` {kwargs} (the model card's and the ones passed) make the "
                    f"{name} of the env PPO trains in {a}, but the policy is evaluated on the "
                    f"standard {target.base_env_id}, whose {name} is {b}; pass kwargs that "
                    f"keep the spaces, or refit the model without them"
                )
    finally:
        trained.close()
        standard.close()


#: Reset seeds of the episodes that score a policy, each plus the run's score seed and
#: the episode's index: the true-reward evaluation, the selection checks, and the kept
#: policy's rescoring (``train_policy(rescore_episodes=K)``); apart for fewer than
#: 10,000 episodes.
EVAL_SEED, SELECT_SEED, RESCORE_SEED = 10_000, 20_000, 30_000


def _selection_callback(target: Target, every: int, episodes: int, seed: int, venv: Any):
    """An SB3 callback that keeps the policy with the best return on the training reward.

    At the first rollout start after every ``every`` steps, and after training (see
    ``finish``), it plays
    ``episodes`` deterministic episodes in a fresh copy of the env PPO trains in (the
    learned reward; the true one for the oracle), with the training VecNormalize's
    current observation statistics, and keeps a copy of the policy and of those
    statistics when the mean return beats every earlier one. It reads no other reward:
    the true return of a learned-reward run is never looked at to choose. It draws no
    random numbers (deterministic actions, a separately seeded env), so training takes
    the same path as without it.
    """
    import copy

    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    normalizer = venv if isinstance(venv, VecNormalize) else None

    class KeepBest(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_at = every
            self.history: list[dict[str, float]] = []
            self.best: tuple[float, int, dict, Any] | None = None
            self.seconds = 0.0
            self.env_steps = 0
            self.env = target.make()
            self.rescored: dict[str, Any] | None = None

        def _on_rollout_start(self) -> None:
            # A rollout starts right after an update: the policy checked is the one
            # PPO has after `num_timesteps` steps (a check inside a rollout would see
            # the policy of its start again).
            if self.num_timesteps >= self.next_at:
                while self.next_at <= self.num_timesteps:
                    self.next_at += every
                self.check()

        def _on_step(self) -> bool:
            return True

        def returns(self, first_seed: int, k: int) -> list[float]:
            """The model's returns over ``k`` deterministic episodes, reset seeded
            ``first_seed + i``; their steps and time are counted."""
            t = time.perf_counter()
            out = []
            for ep in range(k):
                ret = 0.0
                for _, _, r in _play(self.model, normalizer, self.env, first_seed + ep):
                    ret += float(r)
                    self.env_steps += 1
                out.append(ret)
            self.seconds += time.perf_counter() - t
            return out

        def check(self) -> None:
            mean = float(np.mean(self.returns(SELECT_SEED + seed, episodes)))
            t = time.perf_counter()  # the episodes' time is counted; the copy's too
            self.history.append({"step": int(self.num_timesteps), "mean": round(mean, 4)})
            if self.best is None or mean > self.best[0]:
                state = copy.deepcopy(self.model.policy.state_dict())
                rms = None if normalizer is None else copy.deepcopy(normalizer.obs_rms)
                self.best = (mean, int(self.num_timesteps), state, rms)
            self.seconds += time.perf_counter() - t

        def finish(self) -> None:
            """Score the final policy (the one after the last update) too."""
            self.check()

        def rescore(self, k: int) -> None:
            """Score the loaded policy (the kept one, see ``restore_best``) again on
            ``k`` episodes whose starts no check used (the kept score is the best of
            many on the same starts, so it runs high)."""
            returns = self.returns(RESCORE_SEED + seed, k)
            self.rescored = {"episodes": k, "mean": round(float(np.mean(returns)), 4),
                             "returns": [round(x, 4) for x in returns]}  # fmt: skip

        def close(self) -> None:
            self.env.close()

        def restore_best(self) -> None:
            """Load the kept policy (and its observation statistics) into the model."""
            _, _, state, rms = self.best
            self.model.policy.load_state_dict(state)
            if normalizer is not None:
                normalizer.obs_rms = rms

        def summary(self) -> dict[str, Any]:
            mean, step, _, _ = self.best
            return {"by": "mean return on the training reward (the learned one; the true "
                          "one for the oracle), deterministic policy",
                    "every": every, "episodes": episodes, "history": self.history,
                    "best_step": step, "best_mean": round(mean, 4),
                    **({} if self.rescored is None else {"rescore": self.rescored}),
                    "env_steps": self.env_steps, "seconds": round(self.seconds, 2)}  # fmt: skip

    return KeepBest()


#: Seed step between the PPO runs of ``train_policy(ppo_tries=K)``: the fit tries' step.
PPO_SEED_STRIDE = FIT_SEED_STRIDE


def check_positive_int(value: Any, name: str) -> int:
    """``value`` if it is a positive integer (not a bool), else a ValueError naming it.

    Example:
        >>> check_positive_int(2, "workers")
        2
    """
    return _check_int(value, name, 1, "a positive integer")


def check_nonnegative_int(value: Any, name: str) -> int:
    """``value`` if it is an integer of 0 or more (not a bool), else a ValueError naming it.

    Example:
        >>> check_nonnegative_int(0, "rescore_episodes")
        0
    """
    return _check_int(value, name, 0, "an integer of 0 or more")


def _check_int(value: Any, name: str, least: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"`{name}` should be {what}. Received {value!r}")
    return value


def _mean_or_none(values: list[float] | None) -> float | None:
    return None if values is None else round(float(np.mean(values)), 4)


def policy_paths(save_policy: str | os.PathLike) -> dict[str, Path]:
    """Where ``train_policy(save_policy=...)`` writes each file.

    The final policy goes to ``save_policy`` (``.zip`` added if it has no suffix, as
    SB3 does), the kept one (with ``select_every``) beside it as ``<stem>.selected.zip``;
    where PPO normalised observations, each policy's statistics go to
    ``<stem>.obs_norm.npz`` / ``<stem>.selected.obs_norm.npz`` (plain arrays, no pickle).

    Example:
        >>> sorted(p.name for p in policy_paths("runs/hopper").values())
        ['hopper.obs_norm.npz', 'hopper.selected.obs_norm.npz', 'hopper.selected.zip', 'hopper.zip']
    """
    final = Path(save_policy)
    final = final if final.suffix else final.with_suffix(".zip")
    stem = final.name[: -len(final.suffix)]
    return {"final": final, "final_obs_norm": final.with_name(f"{stem}.obs_norm.npz"),
            "selected": final.with_name(f"{stem}.selected{final.suffix}"),
            "selected_obs_norm": final.with_name(f"{stem}.selected.obs_norm.npz")}  # fmt: skip


def _save_trained(model, normalizer, paths: dict[str, Path], part: str) -> dict[str, str]:
    """Write ``model`` to ``paths[part]`` and, if it normalises observations, the
    normaliser's statistics to ``paths[part + "_obs_norm"]``; the paths written."""
    from gym_drex.sources import save_policy

    out = {part: str(save_policy(model, paths[part]))}
    if normalizer is not None and normalizer.norm_obs:
        rms = normalizer.obs_rms
        stats = {"epsilon": np.float64(normalizer.epsilon),
                 "clip_obs": np.float64(normalizer.clip_obs)}  # fmt: skip
        if isinstance(rms, dict):  # Dict observations: one statistic per normalised key
            for key in normalizer.norm_obs_keys:
                stats[f"mean/{key}"], stats[f"var/{key}"] = rms[key].mean, rms[key].var
        else:
            stats["mean"], stats["var"] = rms.mean, rms.var
        with atomic_write(paths[part + "_obs_norm"], "wb") as f:
            np.savez(f, **stats)
        out[part + "_obs_norm"] = str(paths[part + "_obs_norm"])
    else:  # load_trained_policy would pair an older run's statistics with this policy
        paths[part + "_obs_norm"].unlink(missing_ok=True)
    return out


@dataclass
class TrainedPolicy:
    """A PPO policy saved by ``gym-drex train --save-policy``, with the observation
    statistics it was trained with; ``predict`` normalises as training did.

    Example:
        >>> stats = {"mean": np.array([1.0]), "var": np.array([4.0]),
        ...          "epsilon": np.array(0.0), "clip_obs": np.array(10.0)}
        >>> TrainedPolicy(model=None, obs_stats=stats).normalize_obs(np.array([5.0]))
        array([2.], dtype=float32)

        :func:`load_trained_policy` makes one from a saved run (its example trains one).
    """

    model: Any
    obs_stats: dict[str, np.ndarray] | None = None

    def normalize_obs(self, obs):
        """``obs`` as the policy saw it in training (SB3's VecNormalize formula).

        Example:
            >>> TrainedPolicy(None).normalize_obs(1.5)
            1.5
        """
        st = self.obs_stats
        if st is None:
            return obs
        eps, clip = float(st["epsilon"]), float(st["clip_obs"])

        def norm(x, mean, var):
            return np.clip((x - mean) / np.sqrt(var + eps), -clip, clip).astype(np.float32)

        if "mean" in st:
            return norm(obs, st["mean"], st["var"])
        out = dict(obs)
        for name in st:
            if name.startswith("mean/"):
                key = name[len("mean/"):]
                out[key] = norm(obs[key], st[name], st[f"var/{key}"])
        return out

    def predict(self, obs, deterministic: bool = True):
        """SB3's ``predict`` on the normalised ``obs``: ``(action, state)``.

        Example:
            >>> class Echo:  # any SB3-like model
            ...     def predict(self, obs, deterministic=True):
            ...         return obs, None
            >>> stats = {"mean": np.array([1.0]), "var": np.array([4.0]),
            ...          "epsilon": np.array(0.0), "clip_obs": np.array(10.0)}
            >>> TrainedPolicy(Echo(), stats).predict(np.array([3.0]))[0]
            array([1.], dtype=float32)
        """
        return self.model.predict(self.normalize_obs(obs), deterministic=deterministic)


def load_trained_policy(path: str | os.PathLike) -> TrainedPolicy:
    """Load a policy written by ``train_policy(save_policy=path)`` (or its
    ``.selected`` sibling) with its observation statistics, if PPO normalised them.

    The statistics are read with ``allow_pickle=False``; the policy zip is SB3's format,
    which runs cloudpickle on parts of it, so load only files you trust.

    Example:
        >>> import pathlib, tempfile
        >>> tiny = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}  # a 64-step run
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "pendulum"
        >>> _ = train_policy(resolve_target("Pendulum-v1"), timesteps=64, eval_episodes=1,
        ...                  ppo="sb3", ppo_kwargs=tiny, save_policy=out)
        >>> policy = load_trained_policy(out)  # ".zip" may be left out
        >>> type(policy.model).__name__, sorted(policy.obs_stats)  # SB3's VecNormalize stats
        ('PPO', ['clip_obs', 'epsilon', 'mean', 'var'])
        >>> action, _ = policy.predict(np.zeros(3, np.float32), deterministic=True)
        >>> action.shape
        (1,)
    """
    from gym_drex.sources import load_policy

    final = Path(path)
    final = final if final.suffix or final.exists() else final.with_suffix(".zip")
    model = load_policy(final, algo="ppo")
    stats_path = policy_paths(final)["final_obs_norm"]  # <stem>.obs_norm.npz beside it
    stats = None
    if stats_path.exists():
        with np.load(stats_path, allow_pickle=False) as z:
            stats = {k: z[k] for k in z.files}
        missing = {"epsilon", "clip_obs"} - set(stats)
        if missing or not any(k == "mean" or k.startswith("mean/") for k in stats):
            raise ValueError(f"`path`'s observation statistics {str(stats_path)!r} should "
                             f"hold epsilon, clip_obs and mean/var arrays. Found "
                             f"{sorted(stats)}")  # fmt: skip
    return TrainedPolicy(model, stats)


@mujoco_warnings_once()
def train_policy(
    target: Target,
    *,
    timesteps: int,
    seed: int = 0,
    eval_episodes: int = 10,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    save_policy: str | os.PathLike | None = None,
    ppo: str = "zoo",
    ppo_kwargs: dict[str, Any] | None = None,
    select_every: int | None = None,
    select_episodes: int = 5,
    rescore_episodes: int = 0,
    ppo_tries: int = 1,
    workers: int = 1,
    env_modules: tuple[str, ...] | list[str] = (),
) -> dict[str, Any]:
    """Train SB3 PPO on ``target`` and evaluate it on the true reward.

    ``ppo`` picks the settings (``"zoo"`` or ``"sb3"``) and ``ppo_kwargs`` overrides
    single PPO arguments on top (see :func:`ppo_hyperparams`); the record's ``ppo``
    entry has what ran.

    ``select_every`` (off by default) also keeps the policy whose ``select_episodes``
    deterministic episodes score best on the reward PPO trains on, checked every
    ``select_every`` steps and at the end. No true reward is read to choose it (the
    oracle's training reward is the true one). The final policy is evaluated as
    without selection (``eval``: the run is the same), and the kept one beside it
    (``eval_selected``, with the choice in ``selection``). Its episodes are extra
    env steps, not PPO's budget; their time is ``times_s["selection"]``, outside
    ``times_s["train"]`` (the rescore's too, and its steps are in
    ``selection["env_steps"]``).

    ``rescore_episodes = K`` (0, off, by default; needs ``select_every``) scores the
    kept policy again after training, on K episodes from starts no check used
    (``selection["rescore"]``). The kept score is the best of many checks on the same
    starts, so it runs high, most for a policy that lasts from those starts only; the
    rescore does not.

    ``ppo_tries = K`` (1 by default; needs ``select_every``) trains K whole PPO runs,
    seeded ``seed``, ``seed + 1000``, ..., and returns the record of the run whose
    kept policy scores best on the training reward (``selection["best_mean"]``, or
    its rescore with ``rescore_episodes``; ties keep the earlier run). Every run is
    scored on the same episodes (selection, rescoring and evaluation seeded from
    ``seed``), so the first run is the one ``ppo_tries=1`` makes. The true returns of
    every run are in ``ppo_tries["tried"]`` for the record; they are computed after
    the choice and never read by it. ``times_s`` sums the runs; ``workers`` runs that
    many at once (at most ``ppo_tries``), each in its own process (which imports
    ``env_modules`` first, for envs registered by a module; ids registered in this
    process by other means are not seen there).

    ``save_policy`` writes the final policy there, the kept one beside it, and the
    observation statistics of each where PPO normalised them (see :func:`policy_paths`;
    :func:`load_trained_policy` reads them back); the record's ``saved`` lists the files.
    With ``ppo_tries`` they are the kept run's.

    Returns the JSON record (also written atomically to ``out`` when given): config,
    PPO settings and their source, true and learned returns, timings, versions. With
    ``ppo_tries``, ``seed`` is the base seed, and ``eval``, ``ppo`` and ``steps_per_s``
    are the kept run's (its seed is ``ppo_tries["kept_seed"]``).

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
    check_positive_int(timesteps, "timesteps")
    check_positive_int(eval_episodes, "eval_episodes")
    if select_every is not None:
        check_positive_int(select_every, "select_every")
    check_positive_int(select_episodes, "select_episodes")
    check_nonnegative_int(rescore_episodes, "rescore_episodes")
    if rescore_episodes and select_every is None:
        raise ValueError(f"`rescore_episodes` = {rescore_episodes} needs `select_every`: it "
                         f"rescores the policy selection kept. Received None")  # fmt: skip
    check_positive_int(ppo_tries, "ppo_tries")
    check_positive_int(workers, "workers")
    if isinstance(env_modules, str):
        raise TypeError(f"`env_modules` should be a list of module names. Received the "
                        f"string {env_modules!r}; pass [{env_modules!r}]")  # fmt: skip
    if ppo_tries > 1 and select_every is None:
        raise ValueError(f"`ppo_tries` = {ppo_tries} needs `select_every`: the runs are "
                         f"compared by their selection scores. Received None")  # fmt: skip
    _check_eval_env(target)
    ppo_hyperparams(target.base_env_id, ppo, ppo_kwargs)  # bad settings fail before any run
    run = {"target": target, "timesteps": timesteps, "score_seed": seed,
           "eval_episodes": eval_episodes, "ppo": ppo, "ppo_kwargs": ppo_kwargs,
           "select_every": select_every, "select_episodes": select_episodes,
           "rescore_episodes": rescore_episodes}  # fmt: skip
    if ppo_tries == 1:
        record = _train_run(seed=seed, progress=progress, save_policy=save_policy, **run)
    else:
        record = _train_tries(run, seed, ppo_tries, workers, tuple(env_modules), save_policy,
                              progress)
    if out is not None:
        with atomic_write(out, "w") as f:
            json.dump(record, f, indent=2)
            f.write("\n")
    return record


def _train_tries(run: dict[str, Any], seed: int, k: int, workers: int,
                 env_modules: tuple[str, ...], save_policy,
                 progress: bool) -> dict[str, Any]:  # fmt: skip
    """``k`` PPO runs (see :func:`train_policy`'s ``ppo_tries``); the record of the one
    whose kept policy scores best on the training reward."""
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
        pairs = list(zip(seeds, saves, strict=True))
        if workers == 1:
            records = [_train_run(seed=s, save_policy=p, progress=progress, **run)
                       for s, p in pairs]  # fmt: skip
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            with cf.ProcessPoolExecutor(min(workers, k), mp_context=mp.get_context("spawn"),
                                        initializer=_init_try_worker,
                                        initargs=(env_modules, os.getpid())) as pool:  # fmt: skip
                futures = [pool.submit(_train_run, seed=s, save_policy=p, **run)
                           for s, p in pairs]  # fmt: skip
                records = [f.result() for f in futures]
        rescored = bool(run["rescore_episodes"])
        scores = [r["selection"]["rescore"]["mean"] if rescored else r["selection"]["best_mean"]
                  for r in records]  # fmt: skip
        kept = max(range(k), key=lambda i: (scores[i], -i))  # ties keep the earlier run
        record = dict(records[kept])
        if dest is not None:
            for key, f in records[kept]["saved"].items():
                os.replace(f, dest[key])
            for key in ("final_obs_norm", "selected_obs_norm"):  # an older run's statistics
                if key not in records[kept]["saved"]:
                    dest[key].unlink(missing_ok=True)
            record["saved"] = {key: str(dest[key]) for key in records[kept]["saved"]}
    record["seed"] = seed
    record["times_s"] = {key: round(sum(r["times_s"][key] for r in records), 2)
                         for key in record["times_s"]}  # fmt: skip
    record["ppo_tries"] = {
        "rule": "highest training-reward score of the kept policy (selection "
                + ("rescore mean)" if rescored else "best_mean)"),
        "kept_seed": seeds[kept],
        "tried": [{"seed": s, "score": r["selection"]["best_mean"],
                   **({"rescore": r["selection"]["rescore"]["mean"]} if rescored else {}),
                   "best_step": r["selection"]["best_step"],
                   "train_s": r["times_s"]["train"],
                   # recorded after the choice, for the record; never read by it
                   "true_mean": r["eval"]["true_mean"],
                   "true_mean_selected": r["eval_selected"]["true_mean"],
                   "learned_mean_selected": _mean_or_none(r["eval_selected"]["learned_returns"])}
                  for s, r in zip(seeds, records, strict=True)],
    }  # fmt: skip
    return record


def _init_try_worker(modules: tuple[str, ...], parent: int) -> None:
    import importlib
    import warnings

    from gym_drex.fit._mujoco import MujocoWarning
    from gym_drex.bench.grid import _init_local_worker

    _init_local_worker(parent)  # one torch thread; a killed parent leaves no run going
    # The parent made the same envs before the pool (the evaluation check) and showed
    # MuJoCo's warnings once; each worker would show them again. This hides a
    # MuJoCo warning raised only during training too: workers=1 shows those.
    warnings.simplefilter("ignore", MujocoWarning)
    for name in modules:
        importlib.import_module(name)


@mujoco_warnings_once()
def _train_run(
    target: Target, *, timesteps: int, seed: int, score_seed: int, eval_episodes: int,
    ppo: str, ppo_kwargs: dict[str, Any] | None, select_every: int | None,
    select_episodes: int, rescore_episodes: int = 0, progress: bool = False,
    save_policy=None,
) -> dict[str, Any]:  # fmt: skip
    """One PPO run seeded ``seed``; its selection and evaluation episodes are seeded
    from ``score_seed`` (the same for every run of ``ppo_tries``)."""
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
    policy = "MultiInputPolicy" if dict_obs else "MlpPolicy"
    info["policy"] = policy
    model = PPO(policy, venv, seed=seed, device="cpu", verbose=0, **kwargs)
    keep = None
    paths = None if save_policy is None else policy_paths(save_policy)
    saved: dict[str, str] = {}
    selected = None
    try:  # the envs are closed however the run ends
        if select_every is not None:
            keep = _selection_callback(target, select_every, select_episodes, score_seed, venv)
        model.learn(total_timesteps=timesteps, progress_bar=progress, callback=keep)
        if keep is not None:
            keep.finish()
        t_train = time.perf_counter() - t0 - (keep.seconds if keep is not None else 0.0)
        normalizer = venv if isinstance(venv, VecNormalize) else None
        if normalizer is not None:
            normalizer.training = False
        t1 = time.perf_counter()
        ev = evaluate_policy(model, normalizer, target.base_env_id, episodes=eval_episodes,
                             seed=EVAL_SEED + score_seed,
                             reward_model=target.reward_model)  # fmt: skip
        t_eval = time.perf_counter() - t1
        if paths is not None:
            saved.update(_save_trained(model, normalizer, paths, "final"))
        if keep is not None:
            keep.restore_best()
            if rescore_episodes:
                keep.rescore(rescore_episodes)
            selected = evaluate_policy(model, normalizer, target.base_env_id,
                                       episodes=eval_episodes, seed=EVAL_SEED + score_seed,
                                       reward_model=target.reward_model)  # fmt: skip
            if paths is not None:
                saved.update(_save_trained(model, normalizer, paths, "selected"))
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
        "reward_card": _card_summary(target.reward_model),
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
