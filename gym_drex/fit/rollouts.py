"""Stage 2 of D-REX, continued: noisy rollouts of the cloned policy.

:func:`noisy_rollouts` is the stage: ``rollouts_per_level`` rollouts at each noise
level for the ranking, and ``eval_rollouts_per_level`` more, from other env seeds,
held out for the correlation report. All rollouts of a call step together as one
batch: the policy runs once per step on the whole batch, so 100 rollouts cost little
more in torch than one, and the batch (part of what a seeded fit reproduces) is the
same on every machine.

Fixed horizon (improved preset): envs with a ``terminate_when_unhealthy`` option are
made with it off, and each rollout records the step at which the standard env would
have ended (``Rollout.ended``, read from the env's ``is_healthy``); an env that still
ends early is padded to the horizon with its last observation (an absorbing state).
Variable horizon (baseline): a rollout ends when its episode does. The true reward is
recorded for reports only; nothing in reward learning reads it.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gym_drex.fit.config import FitConfig
from gym_drex.fit.noise import ActionNoise

__all__ = [
    "Rollout", "noisy_rollouts", "still_pose_rollouts", "collect_rollouts",
    "make_rollout_env", "flatten_obs", "env_spec", "watches_termination",
]  # fmt: skip

#: Rollout k of a fit at seed s resets its env with seed ``s * ROLLOUT_SEED_STRIDE + k``
#: (held-out rollouts from ``+ 500_000``, the still pose from ``+ 900_000``).
ROLLOUT_SEED_STRIDE = 1_000_003


@dataclass(frozen=True)
class Rollout:
    """One noisy rollout.

    Attributes:
        obs: ``(H + 1, obs_dim)`` flat observations, the reset observation first.
            ``obs[1:]`` are the next-observations s' the reward is computed on.
        acts: ``(H, *act_shape)`` actions taken.
        true_rews: ``(H,)`` the env's reward, for reports only (0 on padding).
        level: the noise level.
        length: real steps before any absorbing padding (``H`` when none).
        ended: in a fixed-horizon rollout of an env made with
            ``terminate_when_unhealthy=False``, the number of steps after which the
            standard env would have terminated (its first unhealthy step); None when
            it stayed healthy or the env has no such option. The states after it are
            the ones a terminating env never shows (see ``FitConfig.offset``).

    Example:
        >>> r = Rollout(np.zeros((4, 3)), np.zeros((3, 1)), np.ones(3), level=0.5, length=3)
        >>> r.obs[1:].shape, r.true_return
        ((3, 3), 3.0)
    """

    obs: np.ndarray
    acts: np.ndarray
    true_rews: np.ndarray
    level: float
    length: int
    ended: int | None = None

    @property
    def true_return(self) -> float:
        """Sum of the env's rewards (reports only).

        Example:
            >>> r = Rollout(np.zeros((3, 1)), np.zeros((2, 1)), np.array([1.0, 2.0]), 0.0, 2)
            >>> r.true_return
            3.0
        """
        return float(self.true_rews.sum())


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The EnvSpec of ``env_id``, importing the module of a ``module:EnvId`` id first.

    Example:
        >>> env_spec("Pendulum-v1").max_episode_steps
        200
    """
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        importlib.import_module(module)
    return gym.spec(env_id)


def _accepts(env_id: str, kwarg: str) -> bool:
    spec = env_spec(env_id)
    if kwarg in (spec.kwargs or {}):
        return True
    try:
        creator = gym.envs.registration.load_env_creator(spec.entry_point)
        return kwarg in inspect.signature(creator).parameters
    except (TypeError, ValueError, ImportError, AttributeError):
        return False


def make_rollout_env(
    env_id: str, *, horizon: int, fixed_horizon: bool, env_kwargs: dict | None = None
) -> gym.Env:
    """Make the env rollouts run in.

    With ``fixed_horizon``, ``terminate_when_unhealthy=False`` is passed where the env
    takes it (the user's ``env_kwargs`` win), and the time limit is the horizon. A
    ``max_episode_steps`` in ``env_kwargs`` (Minari demos carry their dataset's) is
    the env's limit for PPO and evaluation; rollouts run to the horizon instead.

    Example:
        >>> env = make_rollout_env("Pendulum-v1", horizon=50, fixed_horizon=True)
        >>> env.spec.max_episode_steps
        50
    """
    kwargs = dict(env_kwargs or {})
    kwargs.pop("max_episode_steps", None)  # the horizon is the rollouts' limit
    if watches_termination(env_id, fixed_horizon):
        kwargs.setdefault("terminate_when_unhealthy", False)
    return gym.make(env_id, max_episode_steps=horizon, **kwargs)


def watches_termination(env_id: str, fixed_horizon: bool) -> bool:
    """Whether fixed-horizon rollouts of ``env_id`` run past its termination condition
    and record where it would have ended (``Rollout.ended``): the env has a
    ``terminate_when_unhealthy`` option, which they switch off.

    Example:
        >>> watches_termination("Hopper-v5", True), watches_termination("Hopper-v5", False)
        (True, False)
        >>> watches_termination("HalfCheetah-v5", True)
        False
    """
    return fixed_horizon and _accepts(env_id, "terminate_when_unhealthy")


def flatten_obs(space: spaces.Space, obs) -> np.ndarray:
    """One observation as a flat float32 vector (``gymnasium.spaces.flatten``).

    Example:
        >>> flatten_obs(spaces.Box(0, 1, (2, 2)), np.ones((2, 2))).shape
        (4,)
    """
    if isinstance(space, spaces.Box):
        return np.asarray(obs, np.float32).reshape(-1)
    return np.asarray(spaces.flatten(space, obs), np.float32)


def noisy_rollouts(
    env_id: str,
    act: Callable[[np.ndarray], np.ndarray],
    config: FitConfig,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[Rollout], list[Rollout]]:
    """Stage 2: the cloned policy ``act`` rolled out with ``config.noise`` at every
    level of ``config.levels``; returns the ranked rollouts (``rollouts_per_level``
    per level, level by level) and the held-out ones (``eval_rollouts_per_level``).

    Example:
        >>> act = lambda o: np.zeros((len(o), 1), np.float32)
        >>> cfg = FitConfig(noise_levels=2, rollouts_per_level=2, eval_rollouts_per_level=1,
        ...                 horizon=50, noise="gaussian")
        >>> ranked, held_out = noisy_rollouts("Pendulum-v1", act, cfg)
        >>> [r.level for r in ranked], [r.level for r in held_out]
        ([0.0, 0.0, 0.95, 0.95], [0.0, 0.95])
    """
    levels = np.repeat(config.levels, config.rollouts_per_level).tolist()
    eval_levels = np.repeat(config.levels, config.eval_rollouts_per_level).tolist()
    seed = config.seed * ROLLOUT_SEED_STRIDE
    done = (lambda n: None) if progress is None else progress
    ranked = collect_rollouts(env_id, act, levels, config, seed=seed, env_kwargs=env_kwargs,
                              progress=done)  # fmt: skip
    held_out = collect_rollouts(env_id, act, eval_levels, config, seed=seed + 500_000,
                                env_kwargs=env_kwargs,
                                progress=lambda n: done(len(levels) + n))  # fmt: skip
    return ranked, held_out


def still_pose_rollouts(
    env_id: str, config: FitConfig, act_space: spaces.Space, env_kwargs: dict | None = None
) -> list[Rollout]:
    """The still-pose prior's rollouts (``config.still_pose``): ``rollouts_per_level``
    rollouts that hold a reset pose still for the horizon, with zero actions, at the
    method's ``still_pose_level``. Each is one reset observation repeated (other env
    seeds than the noisy rollouts'); no step is run, so no reward, true or learned, is
    read. They join the ranked rollouts, so they also enter the reward net's input
    standardisation (5 of 105 rollouts at the default budget).

    Example:
        >>> from gymnasium.spaces import Box
        >>> cfg = FitConfig(rollouts_per_level=2, horizon=50, still_pose=True)
        >>> rs = still_pose_rollouts("Pendulum-v1", cfg, Box(-2, 2, (1,)))
        >>> len(rs), rs[0].level, bool((rs[0].obs == rs[0].obs[0]).all())
        (2, 0.8, True)
    """
    env = gym.make(env_id, **(env_kwargs or {}))
    try:
        out = []
        for k in range(config.rollouts_per_level):
            obs, _ = env.reset(seed=config.seed * ROLLOUT_SEED_STRIDE + 900_000 + k)
            flat = flatten_obs(env.observation_space, obs)
            h = config.horizon
            # Read only with use_action (then a Box: the fit checks); Dict/Tuple spaces
            # have no shape, and their placeholder is never looked at.
            acts = np.zeros((h, *(act_space.shape or ())), dtype=act_space.dtype or np.float32)
            out.append(Rollout(np.tile(flat, (h + 1, 1)), acts, np.zeros(h),
                               float(config.method.still_pose_level), h))  # fmt: skip
        return out
    finally:
        env.close()


def collect_rollouts(
    env_id: str,
    act: Callable[[np.ndarray], np.ndarray],
    levels: list[float],
    config: FitConfig,
    *,
    seed: int,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[Rollout]:
    """Roll out the greedy policy ``act`` once per entry of ``levels``, with
    ``config.noise`` for ``config.horizon`` steps (fixed or variable horizon, as the
    method says), all rollouts stepping as one batch.

    Rollout ``k`` resets its env with ``seed + k`` and draws its noise from a
    generator seeded by ``(seed, k)``. The greedy actions are computed for the batch's
    live rollouts at once, and a torch policy's batched matmul can round differently
    at another batch size (about 1e-7), which a simulator then amplifies: the same
    arguments give the same rollouts bit for bit.

    Args:
        act: greedy policy on a batch of flat observations ``(N, obs_dim)``.
        levels: one noise level per rollout.
        config: a config with ``noise`` resolved (the fit resolves the preset's).
        progress: called with the number of rollouts finished so far.

    Example:
        >>> act = lambda o: np.zeros((len(o), 1), np.float32)
        >>> rs = collect_rollouts("Pendulum-v1", act, [0.0, 0.5],
        ...                       FitConfig(noise="gaussian", horizon=50), seed=0)
        >>> [r.obs.shape for r in rs], [r.length for r in rs], rs[0].ended
        ([(51, 3), (51, 3)], [50, 50], None)
    """
    n_total = len(levels)
    if n_total == 0:
        return []
    noise = config.noise or config.method.noise
    horizon, fixed_horizon = config.horizon, config.method.fixed_horizon
    envs = [
        make_rollout_env(
            env_id, horizon=horizon, fixed_horizon=fixed_horizon, env_kwargs=env_kwargs
        )
        for _ in range(n_total)
    ]
    obs_space, act_space = envs[0].observation_space, envs[0].action_space
    # Where the termination condition was switched off, watch it instead.
    watch = watches_termination(env_id, fixed_horizon)
    try:
        out = _run_batch(envs, act, list(levels), list(range(n_total)), noise, horizon,
                         fixed_horizon, seed, obs_space, act_space, watch)  # fmt: skip
    finally:
        for e in envs:
            e.close()
    if progress is not None:
        progress(len(out))
    return out


def _run_batch(
    envs, act, levels, idx, noise, horizon, fixed_horizon, seed, obs_space, act_space, watch
):
    n = len(envs)
    # One generator per rollout, so a rollout's noise is the same whatever the batching.
    rngs = [np.random.default_rng([seed, k]) for k in idx]
    noises = [ActionNoise(noise, [lv], act_space, r) for lv, r in zip(levels, rngs, strict=False)]
    obs_dim = spaces.flatdim(obs_space)
    obs = np.zeros((n, horizon + 1, obs_dim), np.float32)
    acts = np.zeros((n, horizon, *act_space.shape), act_space.dtype)
    rews = np.zeros((n, horizon), np.float64)
    length = np.full(n, horizon)
    alive = np.ones(n, bool)
    ended: list[int | None] = [None] * n
    for i, (env, k) in enumerate(zip(envs, idx, strict=False)):
        o, _ = env.reset(seed=seed + k)
        obs[i, 0] = flatten_obs(obs_space, o)
    for t in range(horizon):
        live = np.flatnonzero(alive)
        if len(live) == 0:
            break
        greedy = act(obs[live, t])
        for j, i in enumerate(live):
            a = noises[i](greedy[j : j + 1])[0]
            o, r, term, trunc, _ = envs[i].step(a)
            obs[i, t + 1] = flatten_obs(obs_space, o)
            acts[i, t] = a
            rews[i, t] = r
            if watch and ended[i] is None and not getattr(envs[i].unwrapped, "is_healthy", True):
                ended[i] = t + 1
            if term or trunc:
                alive[i] = False
                length[i] = t + 1
    rollouts = []
    for i in range(n):
        T = int(length[i])
        if fixed_horizon:
            obs[i, T + 1 :] = obs[i, T]  # absorbing state to the horizon
            o, a, r = obs[i], acts[i], rews[i]
        else:
            o, a, r = obs[i, : T + 1], acts[i, :T], rews[i, :T]
        rollouts.append(Rollout(o.copy(), a.copy(), r.copy(), float(levels[i]), T, ended[i]))
    return rollouts
