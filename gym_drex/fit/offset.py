"""The end of stage 4: the constant added to the trained reward (``FitConfig.offset``).

Preferences between equal-length snippets cannot see a constant, but PPO in an env
that terminates can: the constant sets what a step of survival is worth against ending
the episode. So the constant is a choice of the method, made from the rollouts alone
(no true reward is read), by one of three rules:

* ``"floor"``: the reward is >= 0 wherever the rollouts went: +1 for a tanh net, minus
  its smallest value on the rollouts for a linear one. Survival then always pays.
  Ant ships with it (its absorbing constant correlates at -0.36 on oracle play).
* ``"absorbing"`` (the improved preset): where fixed-horizon rollouts ran past the
  env's termination (``terminate_when_unhealthy=False``), the states after it score 0
  on average, so ending an episode is worth what the rollouts' fallen states were.
  A guard keeps it only if the noisier half of the rollouts then scores above 0 before
  terminating: otherwise ending an episode would pay a poor policy (PPO on Walker2d
  fell at once), and the rule falls back to the floor, with a warning.
* ``"lifted"`` (the Hopper recipe): the absorbing constant, made continuous where the
  guard fires (all or nothing: a Hopper fit at -0.003 got +1, on which PPO stood):
  raised just until the noisier half scores :data:`LIFT_MARGIN` standard deviations
  above 0, then until what a starting policy sees (the reset pose held, the
  zero-action rollout) scores that margin too, never above the floor.

Where no rollout passes a termination (no such option, or variable horizons), the
termination rules are the floor (:func:`gym_drex.fit.config.offset_for_env`).
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gym_drex.fit.checks import FitWarning
from gym_drex.fit.config import TERMINATION_RULES, FitConfig
from gym_drex.fit.preferences import SnippetBank
from gym_drex.fit.report import idle_scores
from gym_drex.fit.reward_net import RewardEnsemble
from gym_drex.fit.rollouts import Rollout

__all__ = ["LIFT_MARGIN", "apply_offset"]

#: Offset "lifted": how far above 0 the noisier rollouts (before termination) and a
#: starting policy's states score, in standard deviations of the former's rewards.
LIFT_MARGIN = 0.05


def apply_offset(
    reward: RewardEnsemble, bank: SnippetBank, rollouts: list[Rollout], config: FitConfig,
    env_id: str, env_kwargs: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """Set ``reward.offset`` by ``config.offset`` (resolved by the fit) and return
    report.json's ``offset`` entry: the rule that ran, the ``value`` and the figures it
    was checked on. ``offset`` None (the drex preset) leaves the raw output.

    ``bank`` holds ``rollouts`` first (any rows after them, the still pose, are not
    play and are not read).

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> r = Rollout(np.zeros((61, 3), np.float32), np.zeros((60, 1)), np.zeros(60), 0.0, 60)
        >>> net = RewardEnsemble([RewardNet(3, hidden=(), output="tanh")])
        >>> cfg = FitConfig(horizon=60, offset="floor")
        >>> apply_offset(net, SnippetBank([r]), [r], cfg, "Pendulum-v1", {}), float(net.offset)
        ({'rule': 'floor', 'value': 1.0}, 1.0)
    """
    if config.offset is None:
        return {"rule": "none"}
    start = None
    if config.offset == "lifted":
        start = _start_score(reward, env_id, env_kwargs, config.use_action)
    info = _offset(reward, bank, config.method.output, config.offset, rollouts, start=start)
    reward.offset.fill_(info["value"])
    return info


def _offset(
    reward: RewardEnsemble, bank: SnippetBank, output: str, rule: str, rollouts: list[Rollout],
    start: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The constant of ``rule`` (see the module docstring), as ``value``, with the rule
    that set it and the figures it was checked on.

    ``"absorbing"``: minus the mean reward of the next-observations after each
    rollout's ``ended`` step, kept if the noisier half (noise level at or above the
    median) then scores above 0 on average before termination, else the floor.
    ``"lifted"``: see :func:`_lifted`; ``start`` is a starting policy's raw score
    (:func:`_start_score`).
    """
    steps = np.arange(bank.obs.shape[1])[None, :]
    real = steps < bank.lengths[:, None]  # no padding
    real[len(rollouts) :] = False  # bank rows past the rollouts: the still pose, not play
    info: dict[str, Any] = {}
    if rule in TERMINATION_RULES:
        ended = np.full(len(bank.lengths), bank.obs.shape[1])
        ended[: len(rollouts)] = [bank.obs.shape[1] if r.ended is None else r.ended
                                  for r in rollouts]  # fmt: skip
        after = (steps >= ended[:, None]) & real
        if after.any():
            value = -float(_raw_reward(reward, bank, after).mean())
            noisier = (bank.levels >= np.median(bank.levels[: len(rollouts)]))[:, None]
            pre = _raw_reward(reward, bank, real & ~after & noisier)
            if not pre.size:  # nothing to check the guard on (and, for "lifted", to lift by)
                warnings.warn(
                    f"`offset` {rule!r}: the noisier half of the rollouts ends before any "
                    f"step, so whether ending an episode pays cannot be checked: using "
                    f"offset='floor'",
                    FitWarning,
                    stacklevel=2,
                )
                return {"rule": "floor", "value": _floor(reward, bank, output, real)}
            before = float(pre.mean()) + value
            info = {"noisier_half_before_termination": before}
            if rule == "lifted":
                floor = _floor(reward, bank, output, real)
                return _lifted(value, before, pre, start, floor)
            if before > 0:
                return {"rule": "absorbing", "value": value, **info}
            warnings.warn(
                f"`offset` 'absorbing' would score the noisier half of the rollouts "
                f"{before:.3f} a step before their termination, so ending an episode "
                f"would pay: using offset='floor'",
                FitWarning,
                stacklevel=2,
            )
    return {"rule": "floor", "value": _floor(reward, bank, output, real), **info}


def _floor(reward: RewardEnsemble, bank: SnippetBank, output: str, real: np.ndarray) -> float:
    """Offset ``"floor"``: 1 for tanh, else minus the smallest raw reward on ``real``."""
    return 1.0 if output == "tanh" else -float(_raw_reward(reward, bank, real).min())


def _lifted(
    value: float, before: float, pre: np.ndarray, start: float | None, floor: float
) -> dict[str, Any]:
    """Offset ``"lifted"`` from the absorbing constant ``value``: ``before`` is what
    the noisier half then scores a step before termination, ``pre`` its raw rewards
    there, ``start`` a starting policy's raw score (None: not checked). Where the guard
    fires, the constant is raised until the noisier half scores :data:`LIFT_MARGIN`
    standard deviations of ``pre`` above 0; then until ``start`` scores that margin;
    never above ``floor``. A constant that passes both tests stays (rule
    ``"absorbing"``, the same model)."""
    least = LIFT_MARGIN * float(pre.std())
    lifted = value if before > 0 else -float(pre.mean()) + least
    if start is not None:
        lifted += max(0.0, least - (start + lifted))
    lifted = min(lifted, floor)
    info = {"noisier_half_before_termination": float(pre.mean()) + lifted,
            "start": None if start is None else start + lifted}  # fmt: skip
    if lifted == value:
        return {"rule": "absorbing", "value": value, **info}
    return {"rule": "lifted", "value": lifted, "absorbing": value, "guard": before,
            "least": least, "floor": floor, **info}  # fmt: skip


def _start_score(
    reward: RewardEnsemble, env_id: str, env_kwargs: dict[str, Any], uses_action: bool
) -> float | None:
    """The raw reward (no offset) of what a starting policy sees, for offset
    ``"lifted"``: the lower of the reset pose held and the zero-action rollout
    (:func:`idle_scores`, reset seed 0, the env with its own termination). None where
    the actions are not a Box (no action means "do nothing"). No true reward is read.
    """

    def raw(obs: np.ndarray, act: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            a = None if act is None else torch.as_tensor(act)
            return reward.members(torch.as_tensor(obs), a).mean(0).numpy()

    env = gym.make(env_id, **env_kwargs)
    try:
        act_dim = gym.spaces.flatdim(env.action_space)
        dummy_obs = np.zeros((1, gym.spaces.flatdim(env.observation_space)), np.float32)
        dummy_act = np.zeros((1, act_dim), np.float32) if uses_action else None
        # only the two start figures are read; the dummy demos fill the third
        idle = idle_scores(raw, env, dummy_obs, dummy_act, uses_action=uses_action, seed=0)
    finally:
        env.close()
    return None if idle is None else min(idle["reset_pose"], idle["zero_action"])


def _raw_reward(reward: RewardEnsemble, bank: SnippetBank, mask: np.ndarray) -> np.ndarray:
    """The reward without its offset on the bank's steps where ``mask`` is set."""
    with torch.no_grad():
        obs = torch.as_tensor(bank.obs[mask])
        act = None if bank.acts is None else torch.as_tensor(bank.acts[mask])
        return (reward(obs, act) - reward.offset).double().numpy()
