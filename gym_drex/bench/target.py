"""What ``gym-drex train`` trains on: a learned reward over a base env, or the true one.

:func:`resolve_target` reads the verb's first argument (a ``DREX-*`` id, a model
folder or ``.onnx`` file, or a plain Gymnasium id for the oracle); the :class:`Target`
it returns makes the env PPO trains in. The policy is always scored on the standard
base env, so a target whose env kwargs change the spaces is refused before training
(:func:`check_eval_env`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

__all__ = ["Target", "resolve_target", "check_eval_env", "card_summary", "train_defaults"]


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
            raise ValueError(f"`env` should name the base env of {target!r}: the model "
                             f"records no env id, and env={env!r}")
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


def card_summary(reward_model: str | None) -> dict[str, Any] | None:
    """The reward model's id, sha256, fit config and metrics, and the backend that
    computes it (see :mod:`gym_drex.reward_model`), for the train record (None for
    the oracle).

    Example:
        >>> card_summary(None) is None
        True
    """
    if reward_model is None:
        return None
    from gym_drex.reward_model import RewardModel

    model = RewardModel.load(reward_model)
    card = model.card or {}
    keys = ("id", "sha256", "fit_config", "metrics", "gym_drex_version")
    # The backend the env's wrapper uses too (the same default applies to both loads).
    return {**{k: card.get(k) for k in keys}, "backend": model.backend}


def check_eval_env(target: Target) -> None:
    """The policy is scored on the standard ``base_env_id`` (no kwargs): refuse, before
    any training, an env (its kwargs, a model card's included) whose observation or
    action space differs from that env's, since the policy could not act there.

    Example:
        >>> check_eval_env(resolve_target("Pendulum-v1", env_kwargs={"g": 9.0}))  # same spaces
    """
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


def train_defaults(target: Target) -> dict[str, Any]:
    """The PPO settings ``gym-drex train`` uses for ``target`` unless told otherwise:
    the model card's ``"train"`` entry, else (the oracle, or a card written before 1.0)
    the settings for the base env's kind (:func:`gym_drex.fit.kinds.train_settings`).
    ``"from"`` says which.

    Example:
        >>> d = train_defaults(resolve_target("Pendulum-v1"))
        >>> d["ppo"], d["ppo_tries"], d["timesteps"], d["from"]
        ('zoo', 1, 1000000, "the env's kind (continuing)")
    """
    from gym_drex.fit.kinds import train_settings

    if target.reward_model is not None:
        from gym_drex.reward_model import RewardModel

        card = RewardModel.load(target.reward_model).card or {}
        if isinstance(card.get("train"), dict):
            return {**train_settings(target.base_env_id), **card["train"],
                    "from": "the model card"}  # fmt: skip
    settings = train_settings(target.base_env_id)
    return {**settings, "from": f"the env's kind ({settings['kind']})"}
