"""Fits beyond Box observations and state-only rewards: Dict observations, Discrete
actions, action-dependent rewards; each checked end to end against the runtime."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from fit_helpers import tiny_config

import gym_drex
from gym_drex import Demonstrations, LearnedRewardWrapper, RewardModel
from gym_drex.bench.train import resolve_target, train_policy
from gym_drex.fit.bc import train_bc
from gym_drex.fit.config import FitConfig


def record(env_id, policy, n=2, steps=80):
    env = gym.make(env_id)
    eps = []
    for i in range(n):
        o, _ = env.reset(seed=i)
        obs, acts = [o], []
        for _ in range(steps):
            a = policy(o)
            o, _, term, trunc, _ = env.step(a)
            obs.append(o)
            acts.append(a)
            if term or trunc:
                break
        if isinstance(obs[0], dict):
            obs = {k: np.stack([x[k] for x in obs]) for k in obs[0]}
        eps.append({"obs": obs, "acts": np.array(acts)})
    is_dict = isinstance(env.observation_space, gym.spaces.Dict)
    kw = {"obs_space": env.observation_space} if is_dict else {}
    return Demonstrations.from_episodes(env_id, eps, **kw)


def test_dict_observations_fit_and_wrap(tmp_path):
    import drex_test_envs  # noqa: F401

    def policy(o):
        return np.clip(-2 * o["angle"][1:2] - 0.5 * o["velocity"], -2, 2)

    demos = record("DrexTestDictPendulum-v0", policy)
    assert demos.obs_space["type"] == "Dict"
    res = gym_drex.fit(demos, config=tiny_config(), out_dir=tmp_path / "m")
    env = LearnedRewardWrapper(gym.make("DrexTestDictPendulum-v0"), res.model_path)
    env.reset(seed=0)
    obs, r, *_ = env.step(np.array([0.3], np.float32))
    flat = gym.spaces.flatten(env.observation_space, obs)[None]
    assert r == pytest.approx(float(res.predict(flat)[0]), abs=1e-5)


def test_still_pose_on_dict_observations_and_discrete_actions():
    """The still pose is the flattened reset observation; on Discrete actions it needs
    a state-only reward (zero actions mean holding still only in a Box)."""
    import drex_test_envs  # noqa: F401

    def policy(o):
        return np.clip(-2 * o["angle"][1:2] - 0.5 * o["velocity"], -2, 2)

    res = gym_drex.fit(record("DrexTestDictPendulum-v0", policy),
                       config=tiny_config(still_pose=True))  # fmt: skip
    assert res.card["fit_config"]["still_pose"] is True
    cartpole = record("CartPole-v1", lambda o: int(o[2] > 0), n=4, steps=60)
    cfg = tiny_config(horizon=50, noise="epsilon", still_pose=True)
    assert gym_drex.fit(cartpole, config=cfg).card["fit_config"]["still_pose"] is True
    with pytest.raises(ValueError, match="`still_pose` with `use_action` needs a Box"):
        gym_drex.fit(cartpole, config=dataclasses.replace(cfg, use_action=True))


def test_discrete_actions_with_an_action_dependent_reward(tmp_path):
    demos = record("CartPole-v1", lambda o: int(o[2] + 0.5 * o[3] > 0), steps=120)
    cfg = tiny_config(use_action=True, horizon=100, noise="epsilon")
    res = gym_drex.fit(demos, config=cfg, out_dir=tmp_path / "m")
    model = RewardModel.load(res.out_dir)
    assert model.uses_action and model.act_dim == 2  # one-hot, as the wrapper flattens
    env = LearnedRewardWrapper(gym.make("CartPole-v1"), model)
    env.reset(seed=0)
    obs, r, *_ = env.step(1)
    assert r == pytest.approx(float(res.predict(obs[None], np.array([[0.0, 1.0]]))[0]), abs=1e-5)


def test_the_preset_noise_is_epsilon_on_discrete_actions(tmp_path):
    """The improved preset's OU noise needs a Box: on Discrete actions the preset's noise
    is epsilon-greedy, the only type defined there (no warning: it is the preset's)."""
    demos = record("CartPole-v1", lambda o: int(o[2] + 0.5 * o[3] > 0), steps=120)
    assert tiny_config().noise is None and tiny_config().method.noise == "ou"
    res = gym_drex.fit(demos, config=tiny_config(horizon=100), out_dir=tmp_path / "m")
    assert res.card["fit_config"]["noise"] == "epsilon"  # the card records what ran
    with pytest.raises(ValueError, match="`noise` 'ou' needs a Box action space"):
        gym_drex.fit(demos, config=tiny_config(horizon=100, noise="ou"))


def test_gaussian_noise_on_discrete_actions_is_refused_before_training():
    demos = record("CartPole-v1", lambda o: int(o[2] > 0), n=4, steps=60)
    with pytest.raises(ValueError, match="`noise` 'gaussian' needs a Box action space"):
        gym_drex.fit(demos, config=tiny_config(noise="gaussian"))


def test_action_dependent_model_through_train(tmp_path):
    from fit_helpers import pendulum_demos

    cfg = tiny_config(use_action=True)
    res = gym_drex.fit(pendulum_demos(), config=cfg, out_dir=tmp_path / "m")
    rec = train_policy(resolve_target(str(res.out_dir)), timesteps=128, eval_episodes=1)
    assert len(rec["eval"]["learned_returns"]) == 1


def test_bc_on_discrete_with_a_start_offset():
    space = gym.spaces.Discrete(3, start=1)
    x = np.random.default_rng(0).normal(size=(300, 2)).astype(np.float32)
    y = np.where(x[:, 0] > 0, 3, 1)
    res = train_bc(x, y, gym.spaces.Box(-9, 9, (2,)), space, FitConfig(bc_max_epochs=30))
    acts = res.policy.act(x)
    assert set(np.unique(acts)) <= {1, 2, 3} and (acts == y).mean() > 0.9
