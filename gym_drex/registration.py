"""Register one ``DREX-<Env>-v<k>`` Gymnasium id per reward model in the store.

``import gym_drex`` calls :func:`register_models`, so both ``gym.make("DREX-...")``
after the import and ``gym.make("gym_drex:DREX-...")`` anywhere (Gymnasium imports
the module named before the colon, then looks the id up) find the models.

A registered id builds its base env with ``gym.make(env_id, **env_kwargs)`` and wraps
it in :class:`~gym_drex.wrappers.LearnedRewardWrapper`. The kwargs given to
``gym.make`` reach the base env, except ``reward_model`` which swaps the model. The
time limit stays the base env's: the DREX spec carries the base spec's
``max_episode_steps`` and the base env is built without its own
:class:`~gymnasium.wrappers.TimeLimit`, so there is exactly one and
``gym.make(id, max_episode_steps=N)`` can lengthen or shorten episodes.

A base env whose ``"module:EnvId"`` names a module that is not installed (a
gymnasium-robotics env without the ``robotics`` extra) stays registered, so that
``gym.make`` of its id can say which extra to install (:mod:`gym_drex._base_env`).

The ids follow the store: :func:`gym_drex.store.install` and
:func:`gym_drex.store.remove` tell this module (through the store's change listeners,
so the store never imports registration) to register the new model or drop the
removed one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym

from gym_drex import store
from gym_drex._base_env import base_max_episode_steps, require_env_module

__all__ = ["register_models", "make_env", "make_registered_env", "make_registered_vector_env"]

_ENTRY_POINT = "gym_drex.registration:make_registered_env"
_VECTOR_ENTRY_POINT = "gym_drex.registration:make_registered_vector_env"


def _entry_max_episode_steps(entry: Any) -> int | None:
    """The time limit a DREX spec carries: the base env's registered one.

    Looked up in the registry when the base env is registered in this process, else
    read from the card's ``max_episode_steps`` (written by ``fit`` so that a
    ``module:EnvId`` base needs no import at ``import gym_drex``), else, for an older
    card, looked up after importing the base env's module.
    """
    limit = base_max_episode_steps(entry.env_id)
    if limit is None and entry.env_id.split(":")[-1] not in gym.registry:
        limit = entry.card.get("max_episode_steps")
        if limit is None and ":" in entry.env_id:
            limit = base_max_episode_steps(entry.env_id, load=True)
    return limit


def make_env(
    base_env_id: str | gym.envs.registration.EnvSpec,
    reward_model: Any,
    **env_kwargs: Any,
) -> gym.Env:
    """Make any Gymnasium env and replace its reward with a learned one.

    Args:
        base_env_id: a Gymnasium id (``"module:Env-v0"`` works too) or an EnvSpec.
        reward_model: a ``.onnx`` file, a model folder or a loaded
            :class:`~gym_drex.reward_model.RewardModel`.
        **env_kwargs: passed to :func:`gymnasium.make` (``render_mode``,
            ``max_episode_steps``, the env's own kwargs ...).

    Returns:
        ``LearnedRewardWrapper(gym.make(base_env_id, **env_kwargs), reward_model)``.

    Example:
        >>> from gym_drex.testing import make_linear_model
        >>> import tempfile, pathlib
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx",
        ...                          env_id="Pendulum-v1", obs_dim=3)
        >>> env = make_env("Pendulum-v1", reward_model=path)
        >>> obs, info = env.reset(seed=0)
        >>> obs, rew, term, trunc, info = env.step(env.action_space.sample())
        >>> "original_env_rew" in info
        True

    Raises:
        TypeError, FileNotFoundError: if ``reward_model`` is neither a RewardModel nor
            the path of something that exists (before any env is made).
        ValueError: if the model's observation space does not match the env's.
    """
    from gym_drex.wrappers import LearnedRewardWrapper, _as_model

    reward_model = _as_model(reward_model, "reward_model")  # before any env is made
    if isinstance(base_env_id, str):
        require_env_module(base_env_id, "`base_env_id`")
    env = gym.make(base_env_id, **env_kwargs)
    try:
        return LearnedRewardWrapper(env, reward_model)
    except BaseException:
        env.close()
        raise


def make_registered_env(*, base_env_id: str, reward_model: Any, **env_kwargs: Any) -> gym.Env:
    """Entry point of the registered ``DREX-*`` ids; use ``gym.make`` rather than this.

    Builds the base env without its own TimeLimit when the DREX spec carries the limit
    (see the module docstring), then wraps it.

    Example:
        >>> from gym_drex.testing import make_linear_model
        >>> import tempfile, pathlib
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx",
        ...                          env_id="Pendulum-v1", obs_dim=3)
        >>> env = make_registered_env(base_env_id="Pendulum-v1", reward_model=path)
        >>> type(env).__name__
        'LearnedRewardWrapper'
    """
    if base_max_episode_steps(base_env_id, load=True) is not None:
        env_kwargs.setdefault("max_episode_steps", -1)  # the outer make adds the limit
    env_kwargs.setdefault("disable_env_checker", True)  # the outer make checks the result
    env = make_env(base_env_id, reward_model, **env_kwargs)
    # gym.make replaces the unwrapped spec with the DREX one after this returns; drop
    # any spec a wrapper cached meanwhile so `env.spec` reports the DREX id.
    inner = env
    while isinstance(inner, gym.Wrapper):
        inner._cached_spec = None
        inner = inner.env
    return env


def make_registered_vector_env(
    *,
    num_envs: int,
    base_env_id: str,
    reward_model: Any,
    base_vectorization_mode: str = "sync",
    base_vector_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """Vector entry point of the ``DREX-*`` ids: ``gym.make_vec(id, num_envs)``.

    Builds ``gym.make_vec(base_env_id, num_envs, base_vectorization_mode,
    base_vector_kwargs)`` and wraps it in one
    :class:`~gym_drex.wrappers.LearnedRewardVectorWrapper`, so each step makes one
    batched inference call. Gymnasium hands a vector entry point only ``kwargs``
    (``gym.make_vec`` refuses its own ``vector_kwargs`` here, and its
    ``vectorization_mode`` bypasses the entry point), hence the ``base_`` names:
    ``gym.make_vec(id, 8, base_vectorization_mode="async",
    base_vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})``.

    Args:
        num_envs: number of sub-envs.
        base_env_id: the base Gymnasium id.
        reward_model: a ``.onnx`` file, a model folder or a loaded RewardModel.
        base_vectorization_mode: ``"sync"`` or ``"async"``, for the base envs.
        base_vector_kwargs: for the base vector env, e.g. ``{"autoreset_mode": ...}``.
        **env_kwargs: for each sub-env (``max_episode_steps`` included).

    Example:
        >>> from gym_drex.testing import make_linear_model
        >>> import tempfile, pathlib
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx",
        ...                          env_id="Pendulum-v1", obs_dim=3)
        >>> envs = make_registered_vector_env(num_envs=2, base_env_id="Pendulum-v1",
        ...                                   reward_model=path)
        >>> envs.num_envs
        2
    """
    from gym_drex.wrappers import LearnedRewardVectorWrapper, _as_model

    if base_vectorization_mode not in ("sync", "async"):
        raise ValueError(
            f"`base_vectorization_mode` should be 'sync' or 'async'. "
            f"Received {base_vectorization_mode!r}"
        )
    if base_vector_kwargs is not None and not isinstance(base_vector_kwargs, dict):
        raise TypeError(
            f"`base_vector_kwargs` should be a dict. Received {type(base_vector_kwargs).__name__}"
        )
    reward_model = _as_model(reward_model, "reward_model")  # before any env is made
    require_env_module(base_env_id, "`base_env_id`")
    envs = gym.make_vec(
        base_env_id,
        num_envs=num_envs,
        vectorization_mode=base_vectorization_mode,
        vector_kwargs=base_vector_kwargs,
        **env_kwargs,
    )
    try:
        return LearnedRewardVectorWrapper(envs, reward_model)
    except BaseException:
        envs.close()
        raise


def _is_ours(spec: gym.envs.registration.EnvSpec) -> bool:
    return spec.entry_point == _ENTRY_POINT


def register_models(dirs: list[str | os.PathLike] | None = None) -> list[str]:
    """Register a ``DREX-*`` id for every model in the store; return the ids.

    Bundled models come first, then user models, so a user model installed with
    ``force=True`` under a bundled id wins. Calling this again (after an install, say)
    re-registers quietly; an id that something other than gym-drex registered is left
    alone with a warning.

    Args:
        dirs: model folders (each holding ``model.onnx`` and ``card.json``) to register
            instead of the store's; mostly for tests.

    Example:
        >>> ids = register_models()
        >>> "DREX-HalfCheetah-v0" in ids and all(i in gym.registry for i in ids)
        True
    """
    import warnings

    if isinstance(dirs, (str, os.PathLike)):
        raise TypeError(
            f"`dirs` should be a list of model folders. Received one path: {str(dirs)!r}"
        )
    if dirs is None:
        entries = store.find_models()
    else:
        entries = []
        for d in dirs:
            entry = store._read_entry(Path(d), "user")
            if entry is None:
                raise FileNotFoundError(
                    f"`dirs` should hold model folders with model.onnx and card.json. "
                    f"Received {str(d)!r}"
                )
            entries.append(entry)

    ids = []
    for entry in entries:
        old = gym.registry.get(entry.id)
        if old is not None:
            if not _is_ours(old):
                warnings.warn(
                    f"Model {str(entry.path)!r} asks for id {entry.id!r}, which another "
                    f"package registered ({old.entry_point}); it is not registered",
                    stacklevel=2,
                )
                continue
            del gym.registry[entry.id]
        env_kwargs = dict(entry.env_kwargs)
        # A limit in env_kwargs (Minari demos carry their dataset's) is the id's limit:
        # as a kwarg it would add a second TimeLimit inside.
        limit = env_kwargs.pop("max_episode_steps", None) or _entry_max_episode_steps(entry)
        try:
            gym.register(
                id=entry.id,
                entry_point=_ENTRY_POINT,
                vector_entry_point=_VECTOR_ENTRY_POINT,
                max_episode_steps=limit,
                kwargs={"base_env_id": entry.env_id, "reward_model": str(entry.path), **env_kwargs},
            )
        except gym.error.Error as e:  # one bad card must not break `import gym_drex`
            warnings.warn(
                f"Model {str(entry.path)!r} is not registered: {e}", stacklevel=2
            )
            continue
        ids.append(entry.id)
    return ids


def _follow_store(removed: Path | None = None) -> None:
    """Keep the ids in step with the store after an install or a remove.

    Drops the id of a removed model folder (a bundled model of the same id then comes
    back) and registers what the store holds now.
    """
    if removed is not None:
        for model_id, spec in list(gym.registry.items()):
            if _is_ours(spec) and spec.kwargs.get("reward_model") == str(removed):
                del gym.registry[model_id]
    register_models()


store._change_listeners.append(_follow_store)
