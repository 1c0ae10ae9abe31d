"""The PPO settings ``gym-drex train`` and the grids use: the RL Zoo's, or SB3's defaults.

``ppo="zoo"`` (Table 2's protocol, and a grid's default) takes the RL Baselines3 Zoo's tuned
settings for the env, under its ``-v4`` id (``Hopper-v5`` -> ``Hopper-v4``); an env the
zoo has no entry for gets SB3's defaults plus VecNormalize, as ``ppo="sb3"`` does for
every env. The record of a run says which (``info["source"]``).

The zoo's settings are data here (:data:`ZOO_PPO`), copied from rl-baselines3-zoo's
``hyperparams/ppo.yml`` as installed by rl-zoo3 :data:`ZOO_VERSION`, for the envs the
package and its benchmarks train on, so that training needs no rl-zoo3 (and its
optuna, huggingface_hub, moviepy and sqlalchemy) to read one YAML file. The entries
are the YAML's values as they were read, ``policy_kwargs`` text included, without the
keys no PPO run reads (``n_timesteps``, ``policy``); they resolve to the same PPO
arguments as rl-zoo3's file did, and a run records the same ``settings``.
"""

from __future__ import annotations

import ast
import inspect
import math
import re
from typing import Any

__all__ = ["ZOO_PPO", "ZOO_SOURCE", "ZOO_VERSION", "ppo_hyperparams", "check_ppo_overrides"]

#: Where :data:`ZOO_PPO` comes from, and the rl-zoo3 release its entries were read from.
ZOO_SOURCE = "rl-baselines3-zoo hyperparams/ppo.yml"
ZOO_VERSION = "2.9.2"

_ZOO_NET = ("dict( log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, "
            "net_arch=dict(pi=[256, 256], vf=[256, 256]) )")  # fmt: skip

#: The zoo's PPO entries by zoo id, as :data:`ZOO_SOURCE` gives them (rl-zoo3
#: :data:`ZOO_VERSION`), less ``n_timesteps`` and ``policy``.
ZOO_PPO: dict[str, dict[str, Any]] = {
    "Ant-v4": {"normalize": True},
    "HalfCheetah-v4": {
        "normalize": True, "n_envs": 1, "batch_size": 64, "n_steps": 512, "gamma": 0.98,
        "learning_rate": 2.0633e-05, "ent_coef": 0.000401762, "clip_range": 0.1,
        "n_epochs": 20, "gae_lambda": 0.92, "max_grad_norm": 0.8, "vf_coef": 0.58096,
        "policy_kwargs": _ZOO_NET,
    },
    "Hopper-v4": {
        "normalize": True, "n_envs": 1, "batch_size": 32, "n_steps": 512, "gamma": 0.999,
        "learning_rate": 9.80828e-05, "ent_coef": 0.00229519, "clip_range": 0.2,
        "n_epochs": 5, "gae_lambda": 0.99, "max_grad_norm": 0.7, "vf_coef": 0.835671,
        "policy_kwargs": _ZOO_NET,
    },
    "Pendulum-v1": {
        "n_envs": 4, "n_steps": 1024, "gae_lambda": 0.95, "gamma": 0.9, "n_epochs": 10,
        "ent_coef": 0.0, "learning_rate": 0.001, "clip_range": 0.2, "use_sde": True,
        "sde_sample_freq": 4,
    },
    "Walker2d-v4": {
        "normalize": True, "n_envs": 1, "batch_size": 32, "n_steps": 512, "gamma": 0.99,
        "learning_rate": 5.05041e-05, "ent_coef": 0.000585045, "clip_range": 0.1,
        "n_epochs": 20, "gae_lambda": 0.95, "max_grad_norm": 1, "vf_coef": 0.871923,
    },
}  # fmt: skip

_NORMALIZE = {"norm_obs": True, "norm_reward": True}

# PPO arguments that are not hyperparameters: set by train_policy, or not JSON.
_NOT_OVERRIDABLE = {"self", "policy", "env", "seed", "device", "verbose", "tensorboard_log",
                    "_init_setup_model", "policy_kwargs", "rollout_buffer_class",
                    "rollout_buffer_kwargs"}  # fmt: skip


def _zoo_key(env_id: str) -> str:
    base = env_id.split(":", 1)[-1]
    return re.sub(r"-v5$", "-v4", base)


def _safe_policy_kwargs(text: str) -> dict[str, Any]:
    """Evaluate the zoo's ``policy_kwargs`` text without ``eval``.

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
    env_id: str, ppo: str = "zoo", ppo_kwargs: dict[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """PPO keyword arguments for ``env_id`` and a JSON description of where they came from.

    ``ppo="sb3"`` asks for SB3's defaults plus VecNormalize whatever the zoo has.
    ``ppo_kwargs`` (``{"n_epochs": 1}``) replace single PPO arguments on top of either;
    they are constants (finite numbers, booleans or None) and must be hyperparameters
    of ``stable_baselines3.PPO`` (see :func:`check_ppo_overrides`). VecNormalize's
    reward discount follows ``gamma``.
    Returns ``(ppo_kwargs, info)``: ``ppo_kwargs`` go to ``stable_baselines3.PPO``;
    ``info`` has ``source``, ``zoo_key``, ``normalize`` (VecNormalize kwargs or None),
    ``n_envs``, the settings as JSON and, when given, the ``ppo_kwargs`` as ``overrides``.

    Example:
        >>> kw, info = ppo_hyperparams("HalfCheetah-v5")
        >>> info["source"], kw["n_steps"]
        ('rl-zoo3 2.9.2 hyperparams/ppo.yml [HalfCheetah-v4]', 512)
        >>> info["normalize"]
        {'norm_obs': True, 'norm_reward': True}
        >>> ppo_hyperparams("CartPole-v1")[1]["source"]  # no entry recorded here
        'stable-baselines3 defaults + VecNormalize (no recorded zoo entry)'
        >>> kw, info = ppo_hyperparams("Hopper-v5", "sb3", {"n_epochs": 5})
        >>> kw, info["source"]
        ({'n_epochs': 5}, 'stable-baselines3 defaults + VecNormalize (asked for) + overrides')
    """
    if ppo not in ("zoo", "sb3"):
        raise ValueError(f"`ppo` should be 'zoo' or 'sb3'. Received {ppo!r}")
    overrides = check_ppo_overrides(ppo_kwargs)
    kwargs, info = _base_hyperparams(env_id, ppo)
    if overrides:
        kwargs.update(overrides)
        info["settings"] = {**info["settings"], **overrides}
        info["overrides"] = dict(overrides)
        info["source"] += " + overrides"
    return kwargs, info


def check_ppo_overrides(overrides: Any, name: str = "ppo_kwargs") -> dict[str, Any]:
    """``overrides`` checked as PPO hyperparameter overrides (see :func:`ppo_hyperparams`).

    Example:
        >>> check_ppo_overrides({"gamma": 0.95, "n_epochs": 20})
        {'gamma': 0.95, 'n_epochs': 20}
        >>> check_ppo_overrides({"gama": 0.95})
        Traceback (most recent call last):
        ...
        ValueError: `ppo_kwargs` should name arguments of stable_baselines3.PPO; unknown: ...
    """
    from stable_baselines3 import PPO

    if overrides is None:
        return {}
    if not isinstance(overrides, dict):
        raise ValueError(f"`{name}` should be a dict of PPO arguments. Received {overrides!r}")
    params = set(inspect.signature(PPO.__init__).parameters)
    allowed = params - _NOT_OVERRIDABLE
    fixed = sorted(k for k in overrides if k in params and k not in allowed)
    if fixed:
        raise ValueError(f"`{name}` cannot set {fixed}: train_policy sets them (the seed "
                         f"with `seed`), or they are not plain values")  # fmt: skip
    unknown = sorted(k for k in overrides if k not in params)
    if unknown:
        raise ValueError(f"`{name}` should name arguments of stable_baselines3.PPO; "
                         f"unknown: {unknown}; allowed: {sorted(allowed)}")  # fmt: skip
    for k, v in overrides.items():
        ok = v is None or isinstance(v, (bool, int)) or (
            isinstance(v, float) and math.isfinite(v))
        if not ok:
            raise ValueError(f"`{name}` values should be finite numbers, booleans or None "
                             f"(constants, not schedules); {k} is {v!r}")  # fmt: skip
    return dict(overrides)


def _base_hyperparams(env_id: str, source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    key = _zoo_key(env_id)
    entry = dict(ZOO_PPO.get(key, {})) if source == "zoo" else {}
    if not entry:
        why = "asked for" if source == "sb3" else "no recorded zoo entry"
        info = {"source": f"stable-baselines3 defaults + VecNormalize ({why})",
                "zoo_key": None if source == "sb3" else key, "normalize": dict(_NORMALIZE),
                "n_envs": 1, "settings": {}}  # fmt: skip
        return {}, info
    normalize = entry.pop("normalize", False)
    n_envs = int(entry.pop("n_envs", 1))
    kwargs = dict(entry)
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = _safe_policy_kwargs(kwargs["policy_kwargs"])
    info = {
        "source": f"rl-zoo3 {ZOO_VERSION} hyperparams/ppo.yml [{key}]",
        "zoo_key": key,
        "normalize": dict(_NORMALIZE) if normalize else None,
        "n_envs": n_envs,
        "settings": entry,
    }
    return kwargs, info
