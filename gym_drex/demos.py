"""Demonstrations: the ``demos.npz`` data type, with loading, validation and saving.

A demos file is a plain NumPy ``.npz`` archive, read with ``allow_pickle=False``:

============================  =====================  ==========================================
key                           shape / type           meaning
============================  =====================  ==========================================
``obs``                       (sum T_i + E, d)       T_i + 1 observations per episode, the first
                                                     included, *flattened* to ``d`` columns
``acts``                      (sum T_i, *act_shape)  actions: float for Box, int64 for Discrete
``lengths``                   (E,) int64             steps per episode (each >= 1)
``env_id``                    0-d str                the Gymnasium id the demos come from
``schema_version``            0-d int                1
``rews``                      (sum T_i,) float       optional: true rewards, for reports only
``terminations``              (sum T_i,) bool        optional: as Gymnasium reports them
``truncations``               (sum T_i,) bool        optional: as Gymnasium reports them
``env_kwargs``                0-d str (JSON object)  optional: kwargs for ``gym.make``
``obs_space``, ``act_space``  0-d str (JSON)         optional: ``space_to_json(space)``
``meta``                      0-d str (JSON object)  optional: how the demos were made
============================  =====================  ==========================================

Observations are always stored as a 2-D array. Dict, Tuple, Discrete and
multi-dimensional Box observations are flattened with
:func:`gymnasium.spaces.flatten` (in the space's own key order) and the original
space is recorded in ``obs_space``, so a reader can check the layout against an env
before using it. This is the same layout a reward model's ``obs`` input takes.

Example:
    >>> import numpy as np
    >>> demos = Demonstrations(
    ...     obs=np.zeros((7, 3)), acts=np.zeros((5, 1)), lengths=np.array([2, 3]),
    ...     env_id="Pendulum-v1", rews=np.ones(5))
    >>> demos
    Demonstrations(env_id='Pendulum-v1', n_episodes=2, n_steps=5, obs_dim=3)
    >>> demos.returns
    array([2., 3.])
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from gym_drex._demos_checks import (
    ARRAYS_OPTIONAL,
    JSON_KEYS,
    SCHEMA_VERSION,
    DemonstrationsError,
    as_array,
    check_env,
    is_flat_box,
    parse_raw,
    read_npz,
    suggest,
    validate_fields,
)
from gym_drex._format import atomic_write, space_to_json

__all__ = ["Demonstrations", "DemonstrationsError", "SCHEMA_VERSION", "flatten_batch"]


def flatten_batch(space: spaces.Space, x: Any) -> np.ndarray:
    """Flatten a batch of observations of ``space`` into a 2-D array.

    Row ``t`` equals ``gymnasium.spaces.flatten(space, x_t)``. ``x`` is an array with a
    leading batch axis, a dict of such arrays for a Dict space, a tuple of them for a
    Tuple space, or a list of single observations.

    Example:
        >>> import numpy as np
        >>> from gymnasium.spaces import Box, Dict, Discrete
        >>> space = Dict({"pos": Box(-1, 1, (2,)), "goal": Discrete(3)})
        >>> flatten_batch(space, {"pos": np.zeros((2, 2)), "goal": np.array([0, 2])})
        array([[1., 0., 0., 0., 0.],
               [0., 0., 1., 0., 0.]])

    Raises:
        DemonstrationsError: if the batch does not fit the space.
    """
    if isinstance(x, list):
        if not x:
            return np.zeros((0, spaces.flatdim(space)))
        return np.stack([spaces.flatten(space, xi) for xi in x])
    if isinstance(space, spaces.Box):
        arr = np.asarray(x)
        if arr.shape[1:] != space.shape:
            raise DemonstrationsError(
                f"observations have per-step shape {arr.shape[1:]}, but the observation "
                f"space is a Box of shape {space.shape}"
            )
        return arr.reshape(len(arr), -1)
    if isinstance(space, spaces.Discrete):
        arr = np.asarray(x, dtype=np.int64).reshape(-1) - int(space.start)
        out = np.zeros((len(arr), int(space.n)), dtype=space.dtype)
        out[np.arange(len(arr)), arr] = 1
        return out
    if isinstance(space, spaces.Dict):
        missing = set(space.spaces) - set(x)
        if missing:
            raise DemonstrationsError(
                f"Dict observations lack the keys {sorted(missing)} of the observation space"
            )
        parts = [flatten_batch(s, x[k]) for k, s in space.spaces.items()]
        return np.concatenate(parts, axis=1)
    if isinstance(space, spaces.Tuple):
        parts = [flatten_batch(s, xi) for s, xi in zip(space.spaces, x, strict=True)]
        return np.concatenate(parts, axis=1)
    if isinstance(space, spaces.MultiBinary):
        arr = np.asarray(x)
        return arr.reshape(len(arr), -1)
    # MultiDiscrete and the rest: one step at a time, exactly as gymnasium does it.
    arr = np.asarray(x)
    return np.stack([spaces.flatten(space, xi) for xi in arr])


@dataclass(frozen=True, eq=False, repr=False)
class Demonstrations:
    """Episodes of observations and actions, as stored in a ``demos.npz`` file.

    Episodes are concatenated: episode ``i`` has ``lengths[i]`` steps, so
    ``lengths[i] + 1`` rows of ``obs`` (its first observation included) and
    ``lengths[i]`` rows of ``acts``. The true rewards, when present, are for reports
    only; nothing in gym-drex learns from them.

    Construction validates the fields against each other (see :meth:`validate`).
    Integer actions become int64 and 0/1 flags become bool.

    Attributes:
        obs: ``(sum T_i + E, obs_dim)`` flattened observations.
        acts: ``(sum T_i, *act_shape)`` actions, float for Box and int64 for Discrete.
        lengths: ``(E,)`` int64 steps per episode.
        env_id: the Gymnasium id the demos come from.
        rews: ``(sum T_i,)`` true rewards, or None.
        terminations: ``(sum T_i,)`` bool, or None.
        truncations: ``(sum T_i,)`` bool, or None.
        env_kwargs: keyword arguments for ``gym.make(env_id, **env_kwargs)``.
        obs_space: ``space_to_json(env.observation_space)``, or None.
        act_space: ``space_to_json(env.action_space)``, or None.
        meta: how the demos were made (demonstrator, seeds, ...); free-form JSON.

    Example:
        >>> import numpy as np
        >>> demos = Demonstrations.from_episodes("CartPole-v1", [
        ...     {"obs": np.zeros((3, 4)), "acts": [0, 1], "rews": [1.0, 1.0]},
        ...     {"obs": np.ones((2, 4)), "acts": [1], "rews": [1.0]},
        ... ])
        >>> demos.n_episodes, demos.n_steps, demos.obs_dim
        (2, 3, 4)
        >>> obs, acts = demos.episode(1)
        >>> obs.shape, acts
        ((2, 4), array([1]))
        >>> s, a = demos.transitions()
        >>> s.shape, a.shape
        ((3, 4), (3,))

    Raises:
        DemonstrationsError: if the fields are inconsistent.
    """

    obs: np.ndarray
    acts: np.ndarray
    lengths: np.ndarray
    env_id: str
    rews: np.ndarray | None = None
    terminations: np.ndarray | None = None
    truncations: np.ndarray | None = None
    env_kwargs: dict = field(default_factory=dict)
    obs_space: dict | None = None
    act_space: dict | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        fields = validate_fields(self._fields(), "<memory>")
        for key, value in fields.items():
            object.__setattr__(self, key, value)
        # first action row of each episode (its first observation row is that + i)
        object.__setattr__(self, "_starts", np.concatenate([[0], np.cumsum(self.lengths)[:-1]]))

    def _fields(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def __repr__(self) -> str:
        return (
            f"Demonstrations(env_id={self.env_id!r}, n_episodes={self.n_episodes}, "
            f"n_steps={self.n_steps}, obs_dim={self.obs_dim})"
        )

    # -- sizes -------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        """Number of episodes ``E``.

        Example:
            >>> import numpy as np
            >>> Demonstrations(np.zeros((3, 1)), np.zeros((2, 1)), [2], "Pendulum-v1").n_episodes
            1
        """
        return len(self.lengths)

    @property
    def n_steps(self) -> int:
        """Total number of steps (actions) ``sum T_i``.

        Example:
            >>> import numpy as np
            >>> Demonstrations(np.zeros((3, 1)), np.zeros((2, 1)), [2], "Pendulum-v1").n_steps
            2
        """
        return int(self.lengths.sum())

    @property
    def obs_dim(self) -> int:
        """Number of columns of the flattened observations.

        Example:
            >>> import numpy as np
            >>> Demonstrations(np.zeros((3, 5)), np.zeros((2, 1)), [2], "Pendulum-v1").obs_dim
            5
        """
        return int(self.obs.shape[1])

    @property
    def returns(self) -> np.ndarray | None:
        """Per-episode true return (sum of ``rews``), or None when ``rews`` is absent.

        Example:
            >>> import numpy as np
            >>> Demonstrations(np.zeros((5, 1)), np.zeros((3, 1)), [1, 2], "Pendulum-v1",
            ...                rews=np.array([1.0, 2.0, 3.0])).returns
            array([1., 5.])
        """
        if self.rews is None:
            return None
        return np.add.reduceat(self.rews.astype(np.float64), self._starts)

    # -- access ------------------------------------------------------------------
    def episode(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Observations ``(T_i + 1, obs_dim)`` and actions ``(T_i, ...)`` of episode ``i``.

        Returns views into :attr:`obs` and :attr:`acts`. Negative ``i`` counts from the end.

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.arange(5.0)[:, None], np.zeros((3, 1)), [1, 2],
            ...                    "Pendulum-v1")
            >>> d.episode(1)[0].ravel()
            array([2., 3., 4.])

        Raises:
            IndexError: if there is no episode ``i``.
        """
        n = self.n_episodes
        if not -n <= i < n:
            raise IndexError(f"`i` should be in [{-n}, {n - 1}]. Received {i}")
        i %= n
        a0 = int(self._starts[i])
        t = int(self.lengths[i])
        o0 = a0 + i
        return self.obs[o0 : o0 + t + 1], self.acts[a0 : a0 + t]

    def episodes(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Iterate over ``(obs_i, acts_i)`` for every episode, in order.

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.zeros((5, 1)), np.zeros((3, 1)), [1, 2], "Pendulum-v1")
            >>> [len(a) for _, a in d.episodes()]
            [1, 2]
        """
        for i in range(self.n_episodes):
            yield self.episode(i)

    def transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """The ``(s_t, a_t)`` pairs of every step, for behaviour cloning.

        Returns ``obs_t`` of shape ``(sum T_i, obs_dim)`` (every observation but each
        episode's last) and ``acts`` of shape ``(sum T_i, ...)``.

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.arange(5.0)[:, None], np.zeros((3, 1)), [1, 2],
            ...                    "Pendulum-v1")
            >>> d.transitions()[0].ravel()
            array([0., 2., 3.])
        """
        return self.obs[self._all_but(np.cumsum(self.lengths + 1) - 1)], self.acts

    def scored_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """The ``(s_{t+1}, a_t)`` pairs of every step: what a reward scores.

        A fit, the ``idle`` report and the fidelity benchmarks score a step by the
        observation it leads to (the env's reward for ``a_t`` is paid on ``s_{t+1}``),
        so this returns every observation but each episode's first, with ``acts``.

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.arange(5.0)[:, None], np.zeros((3, 1)), [1, 2],
            ...                    "Pendulum-v1")
            >>> d.scored_steps()[0].ravel()
            array([1., 3., 4.])
        """
        first = np.concatenate([[0], np.cumsum(self.lengths + 1)[:-1]])
        return self.obs[self._all_but(first)], self.acts

    def _all_but(self, rows: np.ndarray) -> np.ndarray:
        """A mask of ``obs`` rows with ``rows`` (one per episode) left out."""
        keep = np.ones(len(self.obs), dtype=bool)
        keep[rows] = False
        return keep

    def with_obs_dtype(self, dtype: Any) -> Demonstrations:
        """A copy with observations cast to ``dtype`` (e.g. float32 for smaller files).

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.zeros((3, 2)), np.zeros((2, 1)), [2], "Pendulum-v1")
            >>> d.with_obs_dtype(np.float32).obs.dtype
            dtype('float32')
        """
        fields = self._fields()
        fields["obs"] = self.obs.astype(dtype)
        return type(self)(**fields)

    # -- validation ----------------------------------------------------------------
    def validate(
        self, env: Any = None, *, min_length: int | None = None, source: str = "<memory>"
    ) -> None:
        """Check the demos against themselves, an env's spaces and a minimum length.

        Args:
            env: a :class:`gymnasium.Env` (or a Gymnasium id, made with
                :attr:`env_kwargs` and closed again) whose observation and action
                spaces the demos must fit; None to skip.
            min_length: the shortest episode allowed, e.g. the snippet length of a fit.
            source: the name used in error messages (a file name).

        Example:
            >>> import numpy as np
            >>> d = Demonstrations(np.zeros((3, 3)), np.zeros((2, 1)), [2], "Pendulum-v1")
            >>> d.validate("Pendulum-v1")
            >>> d.validate(min_length=5, source="demos.npz")
            Traceback (most recent call last):
            ...
            gym_drex.demos.DemonstrationsError: episode 0 in demos.npz has 2 steps, but ...

        Raises:
            DemonstrationsError: on the first inconsistency found.
        """
        validate_fields(self._fields(), source)
        self._check_against(env, min_length, source)

    def _check_against(self, env: Any, min_length: int | None, source: str) -> None:
        if min_length is not None:
            if min_length < 1:
                raise ValueError(f"`min_length` should be at least 1. Received {min_length}")
            short = np.flatnonzero(self.lengths < min_length)
            if short.size:
                i = int(short[0])
                raise DemonstrationsError(
                    f"episode {i} in {source} has {int(self.lengths[i])} steps, but "
                    f"`min_length` is {min_length} (the snippet length); "
                    f"{short.size} of {self.n_episodes} episodes are too short"
                )
        if env is None:
            return
        if isinstance(env, str):
            import gymnasium as gym

            made = gym.make(env, **self.env_kwargs)
            try:
                check_env(self, made, source)
            finally:
                made.close()
        else:
            check_env(self, env, source)

    # -- files ---------------------------------------------------------------------
    @classmethod
    def load(
        cls, path: str | os.PathLike, *, env: Any = None, min_length: int | None = None
    ) -> Demonstrations:
        """Load and validate a ``demos.npz`` file (never unpickling anything).

        Args:
            path: the file.
            env: an env (or id) to check the spaces against, as in :meth:`validate`.
            min_length: the shortest episode allowed (the snippet length of a fit).

        Example:
            >>> import tempfile, pathlib, numpy as np
            >>> p = pathlib.Path(tempfile.mkdtemp()) / "demos.npz"
            >>> Demonstrations(np.zeros((3, 3)), np.zeros((2, 1)), [2], "Pendulum-v1").save(p)
            >>> Demonstrations.load(p, env="Pendulum-v1")
            Demonstrations(env_id='Pendulum-v1', n_episodes=1, n_steps=2, obs_dim=3)

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            DemonstrationsError: if a key is missing, misspelt (the nearest name is
                suggested), of the wrong shape, dtype or schema version, contains NaN
                or inf or pickled data, or does not fit ``env``.
        """
        path = Path(path)
        where = path.name
        fields = validate_fields(parse_raw(read_npz(path), where), where)
        demos = cls(**fields)
        demos._check_against(env, min_length, where)  # fields were checked just above
        return demos

    def save(self, path: str | os.PathLike) -> None:
        """Write the demos to ``path`` (``np.savez_compressed``, atomically).

        The file is written under a temporary name and renamed, so an interrupted
        save never leaves a half-written file. ``path`` is used as given (no ``.npz``
        is appended).

        Example:
            >>> import tempfile, pathlib, numpy as np
            >>> p = pathlib.Path(tempfile.mkdtemp()) / "demos.npz"
            >>> Demonstrations(np.zeros((3, 3)), np.zeros((2, 1)), [2], "Pendulum-v1").save(p)
            >>> sorted(np.load(p).files)
            ['acts', 'env_id', 'env_kwargs', 'lengths', 'meta', 'obs', 'schema_version']
        """
        arrays: dict[str, np.ndarray] = {
            "obs": self.obs,
            "acts": self.acts,
            "lengths": self.lengths,
            "env_id": np.array(self.env_id),
            "schema_version": np.array(SCHEMA_VERSION, dtype=np.int64),
        }
        for key in ARRAYS_OPTIONAL:
            if getattr(self, key) is not None:
                arrays[key] = getattr(self, key)
        for key in JSON_KEYS:
            if getattr(self, key) is not None:
                arrays[key] = np.array(json.dumps(getattr(self, key), sort_keys=True))
        with atomic_write(path, "wb") as f:
            np.savez_compressed(f, **arrays)
        _default_permissions(path)

    @classmethod
    def from_episodes(
        cls, env_id: str, episodes: Sequence[Mapping[str, Any]], **kw: Any
    ) -> Demonstrations:
        """Build demos from a list of per-episode dicts.

        Each episode dict has ``obs`` (``T + 1`` observations: an array, a list, or for
        Dict spaces a dict of arrays) and ``acts`` (``T`` actions), and optionally
        ``rews``, ``terminations`` and ``truncations`` (``T`` values each).

        Args:
            env_id: the Gymnasium id.
            episodes: the episodes, in order.
            **kw: the other fields of :class:`Demonstrations`. ``obs_space`` may be a
                :class:`gymnasium.spaces.Space`: observations are then flattened with
                it and its description is stored. ``act_space`` likewise.

        Example:
            >>> import numpy as np
            >>> from gymnasium.spaces import Box, Dict
            >>> space = Dict({"a": Box(0, 1, (2,)), "b": Box(0, 1, (1,))})
            >>> ep = {"obs": {"a": np.zeros((3, 2)), "b": np.ones((3, 1))}, "acts": [0, 1]}
            >>> d = Demonstrations.from_episodes("Custom-v0", [ep], obs_space=space)
            >>> d.obs[0], d.obs_space["type"]
            (array([0., 0., 1.]), 'Dict')

        Raises:
            DemonstrationsError: if an episode is inconsistent.
        """
        if isinstance(episodes, (Mapping, str, bytes)) or not hasattr(episodes, "__iter__"):
            raise DemonstrationsError(
                "`episodes` should be a list of episodes, each a dict with 'obs' and "
                f"'acts'. Received {type(episodes).__name__}"
                + (" (one episode? pass [episode])" if isinstance(episodes, Mapping) else "")
            )
        episodes = list(episodes)
        if not episodes:
            raise DemonstrationsError("`episodes` is empty; expected at least one episode")
        for i, ep in enumerate(episodes):
            if not isinstance(ep, Mapping):
                raise DemonstrationsError(
                    f"episode {i} should be a dict with 'obs' and 'acts'. Received "
                    f"{type(ep).__name__}"
                )
        space = kw.get("obs_space")
        if isinstance(space, spaces.Space):
            kw["obs_space"] = space_to_json(space)
        if isinstance(kw.get("act_space"), spaces.Space):
            kw["act_space"] = space_to_json(kw["act_space"])
        obs, acts, lengths = [], [], []
        opt: dict[str, list[np.ndarray]] = {k: [] for k in ARRAYS_OPTIONAL}
        for i, ep in enumerate(episodes):
            where = f"episode {i}"
            o, a = _episode_arrays(ep, where, space)
            obs.append(o)
            acts.append(a)
            lengths.append(len(a))
            for k in ARRAYS_OPTIONAL:
                present = ep.get(k) is not None
                if present != (episodes[0].get(k) is not None):
                    raise DemonstrationsError(
                        f"`{k}` is given for some episodes but not for {where}"
                    )
                if present:
                    opt[k].append(np.asarray(ep[k]).reshape(-1))
        fields = {k: np.concatenate(v) for k, v in opt.items() if v}
        fields.update(kw)
        return cls(
            obs=np.concatenate(obs),
            acts=np.concatenate(acts),
            lengths=np.asarray(lengths, dtype=np.int64),
            env_id=env_id,
            **fields,
        )


def _episode_arrays(ep: Mapping[str, Any], where: str, space: Any) -> tuple[np.ndarray, ...]:
    """The flat observations and the actions of one episode dict of
    :meth:`Demonstrations.from_episodes`, checked against each other."""
    missing = [k for k in ("obs", "acts") if k not in ep]
    unknown = [k for k in ep if k not in ("obs", "acts", *ARRAYS_OPTIONAL)]
    if missing or unknown:
        known = ("obs", "acts", *ARRAYS_OPTIONAL)
        hints = [f"`{k}`" + (f" (did you mean `{s}`?)" if (s := suggest(k, known)) else "")
                 for k in unknown]  # fmt: skip
        raise DemonstrationsError(
            f"{where}: missing {missing or 'nothing'}, unknown keys "
            f"{', '.join(hints) or 'none'}"
        )
    if isinstance(space, spaces.Space) and not is_flat_box(space):
        o = flatten_batch(space, ep["obs"])
    elif isinstance(ep["obs"], Mapping) or (
        isinstance(ep["obs"], list | tuple)
        and ep["obs"]
        and isinstance(ep["obs"][0], Mapping)
    ):
        raise DemonstrationsError(
            f"`obs` of {where} holds Dict observations; pass `obs_space` as the "
            f"gymnasium Dict space so they can be flattened"
        )
    else:
        o = as_array("obs", ep["obs"], where)
    a = as_array("acts", ep["acts"], where)
    if o.ndim == 1:  # a scalar observation per step
        o = o[:, None]
    if len(o) != len(a) + 1:
        raise DemonstrationsError(
            f"`obs` of {where} has {len(o)} rows, but its {len(a)} actions need "
            f"{len(a) + 1}: the first observation included"
        )
    return o, a


def _default_permissions(path: str | os.PathLike) -> None:
    """Give a file written through a temporary file the usual ``0o666 & ~umask`` mode."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)

