"""The kind of env a reward is fit for, and the PPO settings its card records for it.

Every card.json carries a ``"train"`` entry: the settings ``gym-drex train`` (and
:func:`gym_drex.bench.train.train_policy`) use for that model unless told otherwise.
A fresh fit gets the settings the measurements support for its *kind* of env. The
kind is read from the env's interface, never from its name:

* ``"terminating"``: the env takes a ``terminate_when_unhealthy`` option, so an
  episode can end early when the body falls (MuJoCo's Hopper, Walker2d, Ant,
  Humanoid). PPO runs with SB3's defaults plus VecNormalize (``ppo="sb3"``): the RL
  Zoo's tuned Hopper settings stand still even on the true reward (oracle 837 against
  3028 with SB3's defaults, benchmarks/RESULTS.md, Table 2), and every Walker2d
  and Ant figure was measured with ``sb3``.
* ``"continuing"``: anything else (HalfCheetah, Pendulum, ...). PPO runs with the RL
  Zoo's settings for the env where it has them (``ppo="zoo"``), SB3's defaults plus
  VecNormalize elsewhere: every HalfCheetah figure was measured with the zoo's.

A fit with the still-pose prior records two PPO tries (``ppo_tries=2``): the only
evidence for that prior (the Hopper recipe, 20 fresh fit seeds) was measured with two
tries and selection by the learned reward.

This module imports no torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["KINDS", "TRAIN_TIMESTEPS", "env_kind", "train_settings"]

#: The kinds of env :func:`env_kind` tells apart.
KINDS = ("terminating", "continuing")
#: PPO's budget in the card: every figure in benchmarks/RESULTS.md is at 1M steps.
TRAIN_TIMESTEPS = 1_000_000


def env_kind(env_id: str) -> str:
    """``"terminating"`` where the env can end an episode early on falling (it takes a
    ``terminate_when_unhealthy`` option), else ``"continuing"``.

    Example:
        >>> env_kind("Hopper-v5"), env_kind("HalfCheetah-v5"), env_kind("Pendulum-v1")
        ('terminating', 'continuing', 'continuing')
    """
    from gym_drex.fit.rollouts import _accepts

    return "terminating" if _accepts(env_id, "terminate_when_unhealthy") else "continuing"


def train_settings(env_id: str, *, still_pose: bool = False) -> dict[str, Any]:
    """The ``"train"`` entry of a card fit for ``env_id``: the PPO settings the
    measurements support for its kind of env (see the module docstring).

    Example:
        >>> train_settings("Hopper-v5")
        {'kind': 'terminating', 'ppo': 'sb3', 'ppo_tries': 1, 'timesteps': 1000000}
        >>> train_settings("HalfCheetah-v5", still_pose=True)["ppo_tries"]
        2
    """
    kind = env_kind(env_id)
    return {
        "kind": kind,
        "ppo": "sb3" if kind == "terminating" else "zoo",
        "ppo_tries": 2 if still_pose else 1,
        "timesteps": TRAIN_TIMESTEPS,
    }
