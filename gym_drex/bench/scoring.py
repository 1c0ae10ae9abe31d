"""Scoring PPO policies: the true-reward evaluation, and the selection by the learned reward.

:func:`evaluate_policy` plays deterministic episodes of the standard base env and
records their true return (and the learned one beside it). :func:`selection_callback`
is what ``train_policy(ppo_tries=K)`` (K > 1) trains with: it keeps the policy that
scores best on the reward PPO trains on, never on the true one.

The selection's constants are stated here, once: a check every :data:`SELECT_EVERY`
steps on :data:`SELECT_EPISODES` episodes, and the kept policy rescored on
:data:`RESCORE_EPISODES` episodes from starts no check used (the kept score is the best
of many checks on the same starts, so it runs high, most for a policy that lasts from
those starts only; the rescore does not). The runs of ``ppo_tries`` are compared by
that rescore (benchmarks/RESULTS.md, the Hopper recipe).
"""

from __future__ import annotations

import copy
import time
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

__all__ = [
    "evaluate_policy", "selection_callback", "SELECT_EVERY", "SELECT_EPISODES",
    "RESCORE_EPISODES", "EVAL_SEED", "SELECT_SEED", "RESCORE_SEED",
]  # fmt: skip

#: Steps between the selection's checks of the policy on the training reward.
SELECT_EVERY = 50_000
#: Deterministic episodes a check plays.
SELECT_EPISODES = 5
#: Episodes the kept policy is rescored on, from starts no check used.
RESCORE_EPISODES = 10

#: Reset seeds of the episodes that score a policy, each plus the run's score seed and
#: the episode's index: the true-reward evaluation, the selection checks, and the kept
#: policy's rescoring; apart for fewer than 10,000 episodes.
EVAL_SEED, SELECT_SEED, RESCORE_SEED = 10_000, 20_000, 30_000


#: The parts of a MuJoCo locomotion env's true reward that its ``info`` reports
#: (Gymnasium's v5 envs), summed per episode by :func:`evaluate_policy`: forward
#: progress against the survival bonus tells a policy that walks from one that stands.
REWARD_PARTS = ("reward_forward", "reward_survive", "reward_ctrl", "reward_contact")


def _play(model, obs_normalizer, env: gym.Env, seed: int):
    """One deterministic episode of ``model`` in ``env``: yields ``(next obs, action,
    reward, info)`` per step. ``obs_normalizer`` is a (frozen or training) VecNormalize
    or None; its statistics are read, never updated."""
    obs, _ = env.reset(seed=seed)
    done = False
    while not done:
        o = obs if obs_normalizer is None else obs_normalizer.normalize_obs(obs)
        action, _ = model.predict(o, deterministic=True)
        obs, r, term, trunc, info = env.step(action)
        yield obs, action, r, info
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
        >>> class Idle:  # Hopper without torque: it topples, most of its return is survival
        ...     def predict(self, obs, deterministic=True):
        ...         return np.zeros(3, np.float32), None
        >>> parts = evaluate_policy(Idle(), None, "Hopper-v5", episodes=1, seed=0)["true_parts"]
        >>> sorted(parts), abs(parts["reward_forward"][0]) < parts["reward_survive"][0]
        (['reward_ctrl', 'reward_forward', 'reward_survive'], True)

    ``true_parts`` (where the env's ``info`` reports them, as Gymnasium's MuJoCo v5
    envs do) sums each of :data:`REWARD_PARTS` per episode, so a record tells a
    policy that walks (``reward_forward``) from one that stands (``reward_survive``).
    They are parts of the true reward: evaluation only, never read to choose.
    """
    from gym_drex.fit.rollouts import flatten_obs
    from gym_drex.reward_model import RewardModel

    rm = None if reward_model is None else RewardModel.load(reward_model)
    env = gym.make(env_id)
    true, learned, lengths, parts = [], [], [], {}
    try:
        for ep in range(episodes):
            ret, lret, n, part = 0.0, 0.0, 0, {}
            for obs, action, r, info in _play(model, obs_normalizer, env, seed + ep):
                ret += float(r)
                for key in REWARD_PARTS:
                    if key in info:
                        part[key] = part.get(key, 0.0) + float(info[key])
                if rm is not None:
                    s = flatten_obs(env.observation_space, obs)[None]
                    a = flatten_obs(env.action_space, action)[None] if rm.uses_action else None
                    lret += float(rm(s, a)[0])
                n += 1
            true.append(ret)
            learned.append(lret)
            lengths.append(n)
            for key, value in part.items():
                parts.setdefault(key, []).append(value)
    finally:
        env.close()
    return {
        "episodes": episodes,
        "true_returns": true,
        "true_mean": float(np.mean(true)),
        "true_std": float(np.std(true)),
        "learned_returns": learned if rm is not None else None,
        "lengths": lengths,
        # the true reward's parts per episode, where the env reports them (evaluation
        # only): "reward_forward" is the forward progress, "reward_survive" the bonus
        **({"true_parts": parts} if parts else {}),
    }


def selection_callback(target: Any, seed: int, venv: Any) -> Any:
    """An SB3 callback that keeps the policy with the best return on the training reward.

    At the first rollout start after every :data:`SELECT_EVERY` steps, and after
    training (``finish``), it plays :data:`SELECT_EPISODES` deterministic episodes in a
    fresh copy of the env PPO trains in (``target.make()``: the learned reward; the
    true one for the oracle), reset seeded ``SELECT_SEED + seed + i``, with the
    training VecNormalize's current observation statistics, and keeps a copy of the
    policy and of those statistics when the mean return beats every earlier one. It
    reads no other reward: the true return of a learned-reward run is never looked at
    to choose. It draws no random numbers (deterministic actions, a separately seeded
    env), so training takes the same path as without it. After training,
    ``restore_best`` loads the kept policy and ``rescore`` plays it on
    :data:`RESCORE_EPISODES` other starts.

    Example:
        >>> from gym_drex.bench.target import resolve_target
        >>> from stable_baselines3 import PPO
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> target = resolve_target("Pendulum-v1")
        >>> venv = make_vec_env(target.make, n_envs=1, seed=0)
        >>> keep = selection_callback(target, 0, venv)
        >>> model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0)
        >>> _ = model.learn(64, callback=keep)
        >>> keep.finish(); keep.restore_best(); keep.rescore(); keep.close()
        >>> s = keep.summary()
        >>> s["every"], s["episodes"], s["best_step"], s["rescore"]["episodes"]
        (50000, 5, 64, 10)
    """
    return _KeepBest(target, seed, venv)


class _KeepBest(BaseCallback):
    """See :func:`selection_callback`."""

    def __init__(self, target: Any, seed: int, venv: Any) -> None:
        super().__init__()
        self.target, self.seed = target, seed
        self.normalizer = venv if isinstance(venv, VecNormalize) else None
        self.every, self.episodes = SELECT_EVERY, SELECT_EPISODES  # read now: tests set them
        self.next_at = self.every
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
                self.next_at += self.every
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
            for _, _, r, _ in _play(self.model, self.normalizer, self.env, first_seed + ep):
                ret += float(r)
                self.env_steps += 1
            out.append(ret)
        self.seconds += time.perf_counter() - t
        return out

    def check(self) -> None:
        mean = float(np.mean(self.returns(SELECT_SEED + self.seed, self.episodes)))
        t = time.perf_counter()  # the episodes' time is counted; the copy's too
        self.history.append({"step": int(self.num_timesteps), "mean": round(mean, 4)})
        if self.best is None or mean > self.best[0]:
            state = copy.deepcopy(self.model.policy.state_dict())
            rms = None if self.normalizer is None else copy.deepcopy(self.normalizer.obs_rms)
            self.best = (mean, int(self.num_timesteps), state, rms)
        self.seconds += time.perf_counter() - t

    def finish(self) -> None:
        """Score the final policy (the one after the last update) too."""
        self.check()

    def rescore(self) -> None:
        """Score the loaded policy (the kept one, see ``restore_best``) again on
        :data:`RESCORE_EPISODES` episodes whose starts no check used."""
        k = RESCORE_EPISODES
        returns = self.returns(RESCORE_SEED + self.seed, k)
        self.rescored = {"episodes": k, "mean": round(float(np.mean(returns)), 4),
                         "returns": [round(x, 4) for x in returns]}  # fmt: skip

    def close(self) -> None:
        self.env.close()

    def restore_best(self) -> None:
        """Load the kept policy (and its observation statistics) into the model."""
        _, _, state, rms = self.best
        self.model.policy.load_state_dict(state)
        if self.normalizer is not None:
            self.normalizer.obs_rms = rms

    def summary(self) -> dict[str, Any]:
        mean, step, _, _ = self.best
        return {"by": "mean return on the training reward (the learned one; the true "
                      "one for the oracle), deterministic policy",
                "every": self.every, "episodes": self.episodes, "history": self.history,
                "best_step": step, "best_mean": round(mean, 4),
                **({} if self.rescored is None else {"rescore": self.rescored}),
                "env_steps": self.env_steps, "seconds": round(self.seconds, 2)}  # fmt: skip

