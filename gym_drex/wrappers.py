"""Wrappers that replace an env's reward with a learned one.

For a step (s, a) -> s' the new reward is R(s'[, a]), computed by a
:class:`~gym_drex.reward_model.RewardModel` on the observation the step returned
(flattened with :func:`gymnasium.spaces.flatten` for Dict and other structured
spaces). The env's own reward is kept in ``info["original_env_rew"]``, as in the
``imitation`` library, for logging and evaluation; it is never used to learn.
"""

from __future__ import annotations

import os
from functools import partial
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import iterate

from gym_drex.reward_model import RewardModel

__all__ = ["LearnedRewardWrapper", "LearnedRewardVectorWrapper"]

ORIGINAL_REWARD_KEY = "original_env_rew"


def _as_model(model: Any, name: str = "model") -> RewardModel:
    """``model`` loaded if it is a path; errors name the caller's argument ``name``."""
    if isinstance(model, RewardModel):
        return model
    if not isinstance(model, (str, os.PathLike)):
        raise TypeError(
            f"`{name}` should be a RewardModel or the path of a .onnx file or model folder. "
            f"Received {type(model).__name__}: {model!r:.80}"
        )
    if not Path(model).expanduser().exists():
        raise FileNotFoundError(
            f"`{name}` should be a RewardModel or the path of a .onnx file or model folder. "
            f"{str(model)!r} does not exist"
        )
    return RewardModel.load(model)


def _flattener(space: spaces.Space):
    """One sample -> 1-D array; a view where the layout allows it."""
    if isinstance(space, spaces.Box):
        return _identity if len(space.shape) == 1 else np.ravel
    return partial(spaces.flatten, space)


def _identity(x: Any) -> Any:
    return x


def _batch_flattener(space: spaces.Space, n: int):
    """A batch of ``n`` samples (as a vector env returns them) -> ``(n, flat_dim)``."""
    if isinstance(space, spaces.Box):
        return lambda batch: np.asarray(batch).reshape(n, -1)  # np.reshape's dispatch: ~1 us
    if isinstance(space, spaces.Dict) and all(
        isinstance(s, spaces.Box) for s in space.spaces.values()
    ):
        keys = list(space.spaces)  # spaces.flatten's order
        return lambda batch: np.concatenate([np.reshape(batch[k], (n, -1)) for k in keys], axis=1)
    batched = gym.vector.utils.batch_space(space, n)
    return lambda batch: np.stack([spaces.flatten(space, x) for x in iterate(batched, batch)])


class LearnedRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace the reward of an env with a learned reward R(s'[, a]).

    The wrapper records the model's *path* (not its session), so ``env.spec`` stays
    JSON-serialisable and ``gym.make(env.spec)`` rebuilds the same env.

    Args:
        env: the env to wrap.
        model: a :class:`~gym_drex.reward_model.RewardModel`, or the path of a
            ``.onnx`` file or model folder.

    Example:
        >>> import gymnasium as gym, tempfile, pathlib
        >>> from gym_drex.testing import make_linear_model
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
        >>> env = LearnedRewardWrapper(gym.make("Pendulum-v1"), path)
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> reward == env.reward_model.reward_one(obs)
        True
        >>> sorted(k for k in info)
        ['original_env_rew']

    Raises:
        TypeError: if ``env`` is not a gymnasium Env or ``model`` not a model or path.
        ValueError: if the model's spaces do not fit the env (both are shown).
    """

    def __init__(self, env: gym.Env, model: RewardModel | str | os.PathLike) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"`env` should be a gymnasium.Env. Received {type(env).__name__}")
        reward_model = _as_model(model)
        reward_model.check_spaces(env)
        # recorded absolute: a spec replayed from another working folder still loads it
        gym.utils.RecordConstructorArgs.__init__(self, model=str(reward_model.path.absolute()))
        gym.Wrapper.__init__(self, env)
        self.reward_model = reward_model
        self._flat_obs = _flattener(env.observation_space)
        self._flat_act = _flattener(env.action_space) if reward_model.uses_action else None

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env; return the learned reward and keep the env's own in ``info``.

        Example:
            >>> import gymnasium as gym, tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
            >>> env = LearnedRewardWrapper(gym.make("Pendulum-v1"), path)
            >>> _ = env.reset(seed=0)
            >>> _, reward, _, _, info = env.step(env.action_space.sample())
            >>> isinstance(reward, float), isinstance(info["original_env_rew"], float)
            (True, True)
        """
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        act = None if self._flat_act is None else self._flat_act(action)
        reward = self.reward_model.reward_one(self._flat_obs(obs), act)
        info[ORIGINAL_REWARD_KEY] = env_reward
        return obs, reward, terminated, truncated, info


class LearnedRewardVectorWrapper(VectorWrapper):
    """Replace the rewards of a vector env with a learned reward, one batched call a step.

    Correct under every Gymnasium autoreset mode:

    * ``NEXT_STEP`` (the default): the step after an episode ends only resets that
      sub-env; it gets reward 0, as the base vector env gives.
    * ``SAME_STEP``: a sub-env that ends returns its reset observation, so the reward
      is computed on ``info["final_obs"]``, the true s'.
    * ``DISABLED``: rewards are computed on the returned observations.

    ``info["original_env_rew"]`` holds the env's own rewards (with an all-true
    ``info["_original_env_rew"]`` mask, following the vector-info convention; one
    read-only array, shared by every step).

    Args:
        env: the vector env to wrap.
        model: a :class:`~gym_drex.reward_model.RewardModel`, or the path of a
            ``.onnx`` file or model folder.

    Example:
        >>> import gymnasium as gym, tempfile, pathlib
        >>> from gym_drex.testing import make_linear_model
        >>> path = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
        >>> envs = LearnedRewardVectorWrapper(gym.make_vec("Pendulum-v1", num_envs=2), path)
        >>> obs, info = envs.reset(seed=0)
        >>> obs, rewards, terminations, truncations, info = envs.step(envs.action_space.sample())
        >>> rewards.shape, info["original_env_rew"].shape
        ((2,), (2,))

    Raises:
        TypeError: if ``env`` is not a VectorEnv or ``model`` not a model or path.
        ValueError: if the model's spaces do not fit the env, or the autoreset mode is
            unknown.
    """

    def __init__(self, env: VectorEnv, model: RewardModel | str | os.PathLike) -> None:
        if not isinstance(env, VectorEnv):
            raise TypeError(
                f"`env` should be a gymnasium.vector.VectorEnv. Received {type(env).__name__}"
            )
        reward_model = _as_model(model)
        reward_model.check_spaces(env)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        try:
            mode = AutoresetMode(mode)
        except ValueError:
            raise ValueError(
                f"`env.metadata['autoreset_mode']` should be one of "
                f"{[m.value for m in AutoresetMode]}. Received {mode!r}"
            ) from None
        super().__init__(env)
        self.reward_model = reward_model
        self.autoreset_mode = mode
        n = env.num_envs
        space = env.single_observation_space
        # A vector env's 1-D Box observations are already (n, dim) (the model checks).
        flat_box = isinstance(space, spaces.Box) and len(space.shape) == 1
        self._flat_obs = _identity if flat_box else _batch_flattener(space, n)
        self._flat_one = _flattener(env.single_observation_space)
        self._flat_act = (
            _batch_flattener(env.single_action_space, n) if reward_model.uses_action else None
        )
        self._resetting = np.zeros(n, dtype=bool)  # NEXT_STEP: sub-envs that reset this step
        # The info mask is the same every step: one read-only array, not one per step.
        self._all_true = np.ones(n, dtype=bool)
        self._all_true.flags.writeable = False

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the sub-envs (see :meth:`gymnasium.vector.VectorEnv.reset`).

        Example:
            >>> import gymnasium as gym, tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
            >>> envs = LearnedRewardVectorWrapper(gym.make_vec("Pendulum-v1", 2), p)
            >>> envs.reset(seed=0)[0].shape
            (2, 3)
        """
        obs, info = self.env.reset(seed=seed, options=options)
        if options is not None and "reset_mask" in options:
            self._resetting[np.asarray(options["reset_mask"], dtype=bool)] = False
        else:
            self._resetting[:] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every sub-env; rewards come from one batched model call.

        Example:
            >>> import gymnasium as gym, tempfile, pathlib
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
            >>> envs = LearnedRewardVectorWrapper(gym.make_vec("Pendulum-v1", 2), p)
            >>> _ = envs.reset(seed=0)
            >>> _, rewards, _, _, info = envs.step(envs.action_space.sample())
            >>> rewards.dtype, "original_env_rew" in info
            (dtype('float64'), True)
        """
        obs, env_rewards, terminations, truncations, info = self.env.step(actions)
        flat = self._flat_obs(obs)
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            ended = np.logical_or(terminations, truncations)
            if ended.any():
                flat = np.array(flat, dtype=np.float64)  # never write into the env's buffer
                final = info.get("final_obs")
                for i in np.flatnonzero(ended):
                    flat[i] = self._flat_one(final[i])
        acts = None if self._flat_act is None else self._flat_act(actions)
        rewards = self.reward_model._rewards64(flat, acts)  # a new array, ours to mask
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            rewards[self._resetting] = 0.0  # cheaper than testing .any() first
            self._resetting = np.logical_or(terminations, truncations)
        info[ORIGINAL_REWARD_KEY] = env_rewards
        info["_" + ORIGINAL_REWARD_KEY] = self._all_true
        return obs, rewards, terminations, truncations, info
