"""Where demonstrations come from: recording a policy, weak PPO demonstrators, Minari.

D-REX needs demonstrations, not good ones: the paper's demonstrators are deliberately
suboptimal (a return of about 700 on HalfCheetah, about 1000 on Hopper), and the
learned reward is meant to let RL do better than them. :func:`train_demonstrator`
makes such a demonstrator by training Stable-Baselines3 PPO with its default
hyperparameters on the env's true reward for a small budget, optionally stopping as
soon as a deterministic evaluation reaches a target return. :func:`record` rolls any
policy out into a :class:`~gym_drex.demos.Demonstrations`, and :func:`from_minari`
converts a local Minari dataset.

Stable-Baselines3 and torch are imported only inside the functions that need them
(``pip install 'gym-drex[train]'``); Minari only inside :func:`from_minari`
(``pip install 'gym-drex[minari]'``).

Example:
    >>> demos = record("CartPole-v1", lambda obs: int(obs[2] > 0), n_episodes=2)
    >>> demos.n_episodes, demos.obs_dim
    (2, 4)
"""

from __future__ import annotations

import json
import logging
import os
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gym_drex._format import space_to_json
from gym_drex.demos import Demonstrations, flatten_batch

__all__ = ["record", "train_demonstrator", "load_policy", "save_policy", "from_minari"]

logger = logging.getLogger(__name__)

#: Stable-Baselines3 algorithms :func:`load_policy` knows, by lower-case name.
_ALGOS = {"ppo": "PPO", "a2c": "A2C", "sac": "SAC", "td3": "TD3", "ddpg": "DDPG", "dqn": "DQN"}


def _require_sb3() -> tuple[Any, Any]:
    try:
        import stable_baselines3
        import torch
    except ImportError as e:
        raise ImportError(
            f"Demonstrator policies need stable-baselines3 and torch ({e.name} is missing): "
            f"pip install 'gym-drex[train]'"
        ) from e
    return stable_baselines3, torch


def _make_env(env_id: str, env_kwargs: dict | None, max_episode_steps: int | None = None):
    kwargs = dict(env_kwargs or {})
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return gym.make(env_id, **kwargs)


def _describe(policy: Any) -> str:
    if hasattr(policy, "predict"):
        return type(policy).__name__
    return getattr(policy, "__qualname__", type(policy).__name__)


def _to_env_action(space: spaces.Space, act: Any) -> Any:
    if isinstance(space, spaces.Discrete):
        return int(np.asarray(act).reshape(-1)[0])
    if isinstance(space, spaces.Box):
        return np.asarray(act, dtype=space.dtype).reshape(space.shape)
    return act


def record(
    env_id: str,
    policy: Any,
    *,
    n_episodes: int,
    seed: int = 0,
    deterministic: bool = True,
    env_kwargs: dict | None = None,
    max_episode_steps: int | None = None,
    obs_dtype: Any = None,
) -> Demonstrations:
    """Roll a policy out for ``n_episodes`` episodes and keep everything it saw.

    Episode ``i`` starts from ``env.reset(seed=seed + i)``, so the same policy, seed
    and env give the same demonstrations. The true rewards are kept for reports only.

    Args:
        env_id: a Gymnasium id (``module:EnvId`` works too).
        policy: a Stable-Baselines3 model (anything with ``predict(obs,
            deterministic=...)``) or a callable ``obs -> action``.
        n_episodes: how many episodes to record (at least 1).
        seed: the first reset seed; also seeds the action space and, for stochastic
            actions, the model (``set_random_seed``).
        deterministic: passed to ``predict``; ignored for a plain callable.
        env_kwargs: keyword arguments for ``gym.make``.
        max_episode_steps: override the env's time limit.
        obs_dtype: cast the stored observations, e.g. ``np.float32`` for smaller files.

    Returns:
        The demonstrations, with ``rews``, ``terminations``, ``truncations``, the
        spaces and a ``meta`` entry describing the policy and the seeds.

    Example:
        >>> import numpy as np
        >>> demos = record("Pendulum-v1", lambda obs: np.array([-obs[2]]), n_episodes=1,
        ...                max_episode_steps=20)
        >>> demos.lengths, demos.acts.shape
        (array([20]), (20, 1))

    Raises:
        ValueError: if ``n_episodes`` is below 1 or ``policy`` cannot act.
    """
    if n_episodes < 1:
        raise ValueError(f"`n_episodes` should be at least 1. Received {n_episodes}")
    if hasattr(policy, "predict"):

        def act_fn(obs: Any) -> Any:
            return policy.predict(obs, deterministic=deterministic)[0]

        if not deterministic and hasattr(policy, "set_random_seed"):
            policy.set_random_seed(seed)
    elif callable(policy):
        act_fn = policy
    else:
        raise ValueError(
            f"`policy` should be a Stable-Baselines3 model or a callable obs -> action. "
            f"Received {type(policy).__name__}"
        )

    env = _make_env(env_id, env_kwargs, max_episode_steps)
    try:
        if env.spec is not None and env.spec.max_episode_steps is None:
            warnings.warn(
                f"{env_id} has no time limit; recording runs until the env terminates "
                f"(pass `max_episode_steps` to cap it)",
                stacklevel=2,
            )
        obs_space, act_space = env.observation_space, env.action_space
        act_space.seed(seed)
        flat = isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1
        episodes = [_record_episode(env, act_fn, seed + i, flat) for i in range(n_episodes)]
    finally:
        env.close()

    from gym_drex import __version__

    meta: dict[str, Any] = {
        "source": "record",
        "policy": _describe(policy),
        "seed": seed,
        "deterministic": deterministic,
        "gym_drex_version": __version__,
    }
    info = getattr(policy, "gym_drex_info", None)
    if isinstance(info, dict):
        meta["demonstrator"] = info
    demos = Demonstrations.from_episodes(
        env_id,
        episodes,
        env_kwargs=dict(env_kwargs or {}),
        obs_space=space_to_json(obs_space),
        act_space=space_to_json(act_space),
        meta=meta,
    )
    return demos.with_obs_dtype(obs_dtype) if obs_dtype is not None else demos


def _record_episode(env: gym.Env, act_fn: Any, seed: int, flat: bool) -> dict[str, np.ndarray]:
    """One episode of ``act_fn`` from ``env.reset(seed=seed)``, as a
    :meth:`~gym_drex.demos.Demonstrations.from_episodes` episode dict."""
    obs_space, act_space = env.observation_space, env.action_space
    obs, _ = env.reset(seed=seed)
    o, a, r, te, tr = [obs], [], [], [], []
    done = False
    while not done:
        action = _to_env_action(act_space, act_fn(obs))
        obs, rew, terminated, truncated, _ = env.step(action)
        o.append(obs)
        a.append(action)
        r.append(float(rew))
        te.append(bool(terminated))
        tr.append(bool(truncated))
        done = terminated or truncated
    return {
        "obs": np.stack(o) if flat else flatten_batch(obs_space, o),
        "acts": np.stack([np.asarray(x) for x in a]),
        "rews": np.asarray(r),
        "terminations": np.asarray(te),
        "truncations": np.asarray(tr),
    }


def _evaluate(model: Any, env: gym.Env, n_episodes: int, seed: int) -> float:
    total = 0.0
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            action = _to_env_action(env.action_space, model.predict(obs, deterministic=True)[0])
            obs, rew, terminated, truncated, _ = env.step(action)
            total += float(rew)
            done = terminated or truncated
    return total / n_episodes


def _stop_at_target(env_id: str, env_kwargs: dict | None, target_return: float,
                    eval_every: int, eval_episodes: int, eval_seed: int,
                    evals: list[list[float]]) -> Any:  # fmt: skip
    """An SB3 callback that evaluates the policy every ``eval_every`` steps (appending
    ``[steps, mean return]`` to ``evals``) and stops training at ``target_return``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _StopAtTarget(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last = 0
            self.eval_env = _make_env(env_id, env_kwargs)

        def _on_step(self) -> bool:
            if self.num_timesteps - self.last < eval_every:
                return True
            self.last = self.num_timesteps
            mean = _evaluate(self.model, self.eval_env, eval_episodes, eval_seed)
            evals.append([int(self.num_timesteps), round(mean, 3)])
            logger.info("%s: %d steps, deterministic eval return %.1f (target %.1f)",
                        env_id, self.num_timesteps, mean, target_return)  # fmt: skip
            return mean < target_return

        def _on_training_end(self) -> None:
            self.eval_env.close()

    return _StopAtTarget()


def train_demonstrator(
    env_id: str,
    *,
    timesteps: int,
    seed: int = 0,
    target_return: float | None = None,
    env_kwargs: dict | None = None,
    eval_every: int = 10_000,
    eval_episodes: int = 3,
    ppo_kwargs: dict | None = None,
) -> Any:
    """Train a deliberately suboptimal PPO demonstrator on the env's true reward.

    Stable-Baselines3 PPO with its default hyperparameters (plus ``ppo_kwargs``), on
    CPU with one torch thread, for at most ``timesteps`` steps. With
    ``target_return``, a deterministic evaluation of ``eval_episodes`` episodes (reset
    seeds ``seed + 1_000_000 + k``, apart from the recording seeds) runs every
    ``eval_every`` steps and training stops once its mean return reaches the target.
    The settings used, the evaluations and the steps actually trained are attached
    to the model as ``model.gym_drex_info``, and :func:`record` stores them in the
    demos' ``meta``.

    Args:
        env_id: a Gymnasium id.
        timesteps: the training budget (PPO rounds it up to whole rollouts).
        seed: seeds PPO and the env.
        target_return: stop early once the evaluation mean reaches it; None to
            train for the whole budget.
        env_kwargs: keyword arguments for ``gym.make``.
        eval_every: steps between evaluations (only with ``target_return``).
        eval_episodes: episodes per evaluation.
        ppo_kwargs: extra keyword arguments for ``stable_baselines3.PPO``.

    Returns:
        The trained ``stable_baselines3.PPO`` model.

    Example:
        >>> model = train_demonstrator("Pendulum-v1", timesteps=64,
        ...                            ppo_kwargs={"n_steps": 64, "batch_size": 32})
        >>> model.gym_drex_info["timesteps_trained"]
        64

    Raises:
        ImportError: without stable-baselines3 or torch (``pip install 'gym-drex[train]'``).
        ValueError: for a non-positive ``timesteps``, ``eval_every`` or ``eval_episodes``.
    """
    for name, value in (
        ("timesteps", timesteps),
        ("eval_every", eval_every),
        ("eval_episodes", eval_episodes),
    ):
        if value < 1:
            raise ValueError(f"`{name}` should be at least 1. Received {value}")
    sb3, torch = _require_sb3()
    torch.set_num_threads(1)
    ppo_kwargs = dict(ppo_kwargs or {})
    env = _make_env(env_id, env_kwargs)
    policy = "MultiInputPolicy" if isinstance(env.observation_space, spaces.Dict) else "MlpPolicy"
    evals: list[list[float]] = []
    eval_seed = seed + 1_000_000

    start = time.perf_counter()
    model = sb3.PPO(policy, env, seed=seed, device="cpu", verbose=0, **ppo_kwargs)
    callback = None
    if target_return is not None:
        callback = _stop_at_target(env_id, env_kwargs, target_return, eval_every, eval_episodes,
                                   eval_seed, evals)  # fmt: skip
    model.learn(total_timesteps=timesteps, callback=callback)
    wall = time.perf_counter() - start
    env.close()
    stopped = bool(evals) and target_return is not None and evals[-1][1] >= target_return
    model.gym_drex_info = {
        "algo": "PPO",
        "policy": policy,
        "hyperparameters": "stable-baselines3 defaults" + (" + ppo_kwargs" if ppo_kwargs else ""),
        "ppo_kwargs": ppo_kwargs,
        "env_id": env_id,
        "env_kwargs": dict(env_kwargs or {}),
        "seed": seed,
        "timesteps_budget": int(timesteps),
        "timesteps_trained": int(model.num_timesteps),
        "target_return": target_return,
        "eval_every": eval_every if target_return is not None else None,
        "eval_episodes": eval_episodes if target_return is not None else None,
        "evals": evals,
        "stopped_at_target": stopped,
        "wall_time_s": round(wall, 1),
        "torch_threads": 1,
        "stable_baselines3_version": sb3.__version__,
    }
    logger.info(
        "%s: trained PPO for %d of %d steps in %.0f s%s",
        env_id,
        model.num_timesteps,
        timesteps,
        wall,
        " (reached target_return)" if stopped else "",
    )
    return model


def _algo_from_zip(path: Path) -> str | None:
    """The algorithm of an SB3 zip, read from its JSON ``data`` entry (no unpickling)."""
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        return None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    parts = module.split(".")
    if len(parts) >= 3 and parts[0] == "stable_baselines3":
        name = parts[1]
        if name == "common":  # ActorCriticPolicy: PPO and A2C share it
            return "ppo"
        if name == "td3":  # DDPG uses TD3Policy; TD3 loads it either way
            return "td3"
        return name if name in _ALGOS else None
    return None


def load_policy(path: str | os.PathLike, *, algo: str | None = None) -> Any:
    """Load a Stable-Baselines3 model zip to act as a demonstrator.

    The algorithm is read from the zip's JSON metadata when ``algo`` is None. Loading
    an SB3 zip runs cloudpickle on parts of it (that is SB3's format), so load only
    files you trust; gym-drex's own files never contain pickled data.

    Args:
        path: the ``.zip`` written by ``model.save`` (``.zip`` is appended if missing).
        algo: one of ``ppo``, ``a2c``, ``sac``, ``td3``, ``ddpg``, ``dqn``.

    Example:
        >>> import tempfile, pathlib
        >>> from stable_baselines3 import PPO
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "model.zip"
        >>> _ = save_policy(PPO("MlpPolicy", "Pendulum-v1", n_steps=64, device="cpu"), path)
        >>> type(load_policy(path)).__name__  # the algorithm read off the zip
        'PPO'

    Raises:
        FileNotFoundError: if the file does not exist.
        ValueError: for an unknown ``algo`` or one that cannot be read off the file.
        ImportError: without stable-baselines3 (``pip install 'gym-drex[train]'``).
    """
    p = Path(path)
    if not p.exists() and p.with_suffix(".zip").exists():
        p = p.with_suffix(".zip")
    if not p.exists():
        raise FileNotFoundError(f"`policy` file {str(path)!r} does not exist")
    if not zipfile.is_zipfile(p):
        raise ValueError(f"`policy` file {str(p)!r} is not a Stable-Baselines3 .zip")
    if algo is None:
        algo = _algo_from_zip(p)
        if algo is None:
            raise ValueError(
                f"could not tell which algorithm wrote {str(p)!r}; pass `algo` "
                f"(one of {', '.join(_ALGOS)})"
            )
    key = algo.lower()
    if key not in _ALGOS:
        import difflib

        near = difflib.get_close_matches(key, list(_ALGOS), n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ValueError(f"`algo` should be one of {', '.join(_ALGOS)}. Received {algo!r}{hint}")
    found = _algo_from_zip(p)  # its policy class: PPO/A2C share one, as TD3/DDPG do
    family = {"ppo": ("ppo", "a2c"), "td3": ("td3", "ddpg")}.get(found or "", (found,))
    if found is not None and key not in family:
        raise ValueError(f"`algo` {algo!r} does not match {str(p)!r}, whose policy was "
                         f"written by {' or '.join(f.upper() for f in family)}")  # fmt: skip
    sb3, torch = _require_sb3()
    torch.set_num_threads(1)
    return getattr(sb3, _ALGOS[key]).load(p, device="cpu")


def save_policy(model: Any, path: str | os.PathLike) -> Path:
    """Save an SB3 model atomically to ``path`` (written to a temporary name, renamed).

    Example:
        >>> import tempfile, pathlib
        >>> from stable_baselines3 import PPO
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "policy.zip"
        >>> save_policy(PPO("MlpPolicy", "Pendulum-v1", n_steps=64, device="cpu"), path).name
        'policy.zip'
    """
    from gym_drex._format import atomic_write
    from gym_drex.demos import _default_permissions

    p = Path(path)
    with atomic_write(p, "wb") as f:
        model.save(f)
    _default_permissions(p)
    return p


def _minari_root() -> Path:
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def _jsonable(d: dict, what: str) -> dict:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
        except (TypeError, ValueError):
            warnings.warn(f"{what}: dropping {k!r}, which is not JSON-serialisable", stacklevel=3)
            continue
        out[k] = v
    return out


def from_minari(
    path_or_id: str | os.PathLike,
    *,
    env_id: str | None = None,
    n_episodes: int | None = None,
    obs_dtype: Any = None,
) -> Demonstrations:
    """Convert a local Minari dataset into :class:`~gym_drex.demos.Demonstrations`.

    Nothing is downloaded. ``path_or_id`` is a dataset folder (the one holding
    ``data/``, or ``data/`` itself) or a dataset id looked up in the local Minari
    datasets folder (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``).
    Dict observations are flattened with the dataset's observation space.

    Args:
        path_or_id: the dataset folder or id, e.g. ``"mujoco/hopper/medium-v0"``.
        env_id: the Gymnasium id to record; by default the dataset's ``env_spec``.
        n_episodes: keep only the first ``n_episodes`` episodes.
        obs_dtype: cast the stored observations, e.g. ``np.float32``.

    Example:
        >>> demos = from_minari("mujoco/hopper/medium-v0")  # doctest: +SKIP
        >>> demos.env_id  # doctest: +SKIP
        'Hopper-v5'

    Raises:
        ImportError: without minari (``pip install 'gym-drex[minari]'``).
        FileNotFoundError: if the dataset is not on this machine.
        ValueError: if the dataset records no env and ``env_id`` is not given.
    """
    try:
        import minari
    except ImportError as e:
        raise ImportError(
            f"Reading Minari datasets needs minari ({e.name} is missing): "
            f"pip install 'gym-drex[minari]'"
        ) from e
    p = Path(path_or_id)
    if (p / "data").is_dir():
        data_path = p / "data"
    elif p.is_dir() and p.name == "data":
        data_path = p
    elif p.exists():
        raise FileNotFoundError(
            f"{str(p)!r} is not a Minari dataset folder (it has no `data/` folder)"
        )
    else:
        root = _minari_root()
        data_path = root / str(path_or_id) / "data"
        if not data_path.is_dir():
            raise FileNotFoundError(
                f"Minari dataset {str(path_or_id)!r} is not in the local Minari datasets "
                f"folder {str(root)!r} (set by $MINARI_DATASETS_PATH), and no such path "
                f"exists. gym-drex never downloads; get it with "
                f"`minari download {path_or_id}`, or pass the dataset's folder"
            )
    dataset = minari.MinariDataset(str(data_path))
    spec = dataset.env_spec
    if env_id is None:
        if spec is None:
            raise ValueError(
                f"Minari dataset {str(path_or_id)!r} records no env; pass `env_id`"
            )
        env_id = spec.id
    env_kwargs = _jsonable(dict(spec.kwargs), "env_spec.kwargs") if spec is not None else {}
    if spec is not None and spec.id in gym.registry and spec.id == env_id:
        # keep a time limit the dataset was collected with, if it is not the id's own
        if spec.max_episode_steps != gym.registry[spec.id].max_episode_steps:
            env_kwargs.setdefault("max_episode_steps", spec.max_episode_steps)
    obs_space = dataset.observation_space
    if n_episodes is not None and n_episodes < 1:
        raise ValueError(f"`n_episodes` should be at least 1. Received {n_episodes}")
    episodes = []
    for i, ep in enumerate(dataset.iterate_episodes()):
        if n_episodes is not None and i >= n_episodes:
            break
        episodes.append(
            {
                "obs": ep.observations,
                "acts": np.asarray(ep.actions),
                "rews": np.asarray(ep.rewards, dtype=np.float64),
                "terminations": np.asarray(ep.terminations, dtype=bool),
                "truncations": np.asarray(ep.truncations, dtype=bool),
            }
        )
    meta = {
        "source": "minari",
        "dataset_id": dataset.spec.dataset_id,
        "minari_version": minari.__version__,
    }
    demos = Demonstrations.from_episodes(
        env_id,
        episodes,
        env_kwargs=env_kwargs,
        obs_space=obs_space,
        act_space=dataset.action_space,
        meta=meta,
    )
    return demos.with_obs_dtype(obs_dtype) if obs_dtype is not None else demos
