"""Tests of gym_drex/wrappers.py."""

from __future__ import annotations

import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from gym_drex.reward_model import RewardModel
from gym_drex.wrappers import LearnedRewardVectorWrapper, LearnedRewardWrapper, _batch_flattener


# ---------------------------------------------------------------- single env
def test_reward_is_model_of_next_obs(cheetah_model):
    model = RewardModel.load(cheetah_model)
    env = LearnedRewardWrapper(gym.make("HalfCheetah-v5"), cheetah_model)
    bare = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=3)
    bare_obs, _ = bare.reset(seed=3)
    np.testing.assert_array_equal(obs, bare_obs)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1, 1, 6).astype(np.float32)
        obs, rew, term, trunc, info = env.step(a)
        _, bare_rew, *_ = bare.step(a)
        assert isinstance(rew, float)
        assert rew == pytest.approx(float(model(obs[None])[0]), abs=1e-7)
        assert info["original_env_rew"] == bare_rew


def test_accepts_loaded_model_and_records_path(cheetah_model):
    model = RewardModel.load(cheetah_model)
    env = LearnedRewardWrapper(gym.make("HalfCheetah-v5"), model)
    assert env.reward_model is model
    spec = env.spec
    assert spec.additional_wrappers[-1].kwargs == {"model": str(cheetah_model)}
    json.loads(spec.to_json())  # serialisable
    again = gym.make(spec)
    assert isinstance(again, LearnedRewardWrapper)
    assert again.reward_model.path == cheetah_model


def test_a_relative_model_path_is_recorded_absolute(cheetah_model, monkeypatch, tmp_path):
    """The spec and a pickled model must load again from another working folder."""
    monkeypatch.chdir(cheetah_model.parent)
    env = LearnedRewardWrapper(gym.make("HalfCheetah-v5"), cheetah_model.name)
    monkeypatch.chdir(tmp_path)
    assert env.spec.additional_wrappers[-1].kwargs == {"model": str(cheetah_model)}
    assert gym.make(env.spec).reward_model.path == cheetah_model
    assert pickle.loads(pickle.dumps(env.reward_model)).path == cheetah_model


def test_bad_arguments(cheetah_model):
    with pytest.raises(TypeError, match=r"`env` should be a gymnasium.Env\. Received str"):
        LearnedRewardWrapper("HalfCheetah-v5", cheetah_model)
    with pytest.raises(TypeError, match=r"`model` should be a RewardModel or the path.*int"):
        LearnedRewardWrapper(gym.make("HalfCheetah-v5"), 3)
    with pytest.raises(ValueError, match=r"expects observations .*'Hopper-v5'"):
        LearnedRewardWrapper(gym.make("Hopper-v5"), cheetah_model)  # at make time
    with pytest.raises(FileNotFoundError, match=r"none\.onnx' does not exist"):
        LearnedRewardWrapper(gym.make("Hopper-v5"), cheetah_model.with_name("none.onnx"))


class DictEnv(gym.Env):
    """Dict observations with a Discrete part, a few steps long."""

    observation_space = spaces.Dict(
        {"pos": spaces.Box(-1, 1, (2,), np.float32), "mode": spaces.Discrete(3)}
    )
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return {"pos": np.array([self.t / 10, -self.t / 10], np.float32), "mode": self.t % 3}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, self.t >= 4, False, {}


def test_dict_observations_are_flattened(make_onnx):
    space = DictEnv.observation_space
    w = np.arange(1.0, 6.0)
    path = make_onnx(obs_dim=5, obs_space=space, weights=w, tanh=False)
    env = LearnedRewardWrapper(DictEnv(), path)
    env.reset(seed=0)
    obs, rew, *_ = env.step(np.zeros(1, np.float32))
    flat = spaces.flatten(space, obs)  # [mode one-hot (3), pos (2)] in the Dict's key order
    assert rew == pytest.approx(float(flat @ w))


def test_action_model_gets_flattened_action(make_onnx):
    w = np.array([0, 0, 0, 0, 1.0, -1.0])  # only the one-hot action counts
    path = make_onnx(obs_dim=4, act_dim=2, weights=w, env_id="CartPole-v1", tanh=False,
                     act_space=spaces.Discrete(2))
    env = LearnedRewardWrapper(gym.make("CartPole-v1"), path)
    env.reset(seed=0)
    assert env.step(0)[1] == 1.0 and env.step(1)[1] == -1.0


def test_gymnasium_check_env(cheetah_model):
    from gymnasium.utils.env_checker import check_env

    env = LearnedRewardWrapper(gym.make("HalfCheetah-v5"), cheetah_model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # HalfCheetah's own notes (infinite bounds ...)
        check_env(env, skip_render_check=True)  # MuJoCo rendering needs a display


def test_sb3_check_env(cheetah_model):
    from stable_baselines3.common.env_checker import check_env

    check_env(LearnedRewardWrapper(gym.make("HalfCheetah-v5"), cheetah_model), warn=True)


# ---------------------------------------------------------------- vector env
N_ENVS = 3


def _cartpole(max_steps):
    # Different episode lengths per sub-env (CartPole terminates, the limit truncates).
    return lambda: gym.make("CartPole-v1", max_episode_steps=max_steps)


@pytest.fixture
def cartpole_act_model(make_onnx):
    w = np.array([1.0, -0.5, 2.0, 0.3, 0.7, -0.7])
    return RewardModel.load(
        make_onnx(obs_dim=4, act_dim=2, weights=w, env_id="CartPole-v1",
                  act_space=spaces.Discrete(2))
    )


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_vector_matches_per_env_wrapping(cartpole_act_model, mode):
    model = cartpole_act_model
    fns = [_cartpole(m) for m in (6, 9, 200)]
    wrapped = LearnedRewardVectorWrapper(SyncVectorEnv(fns, autoreset_mode=mode), model)
    per_env = SyncVectorEnv(
        [lambda f=f: LearnedRewardWrapper(f(), model) for f in fns], autoreset_mode=mode
    )
    assert wrapped.autoreset_mode is mode
    obs_a, _ = wrapped.reset(seed=7)
    obs_b, _ = per_env.reset(seed=7)
    rng = np.random.default_rng(0)
    boundaries = 0
    for _ in range(40):
        actions = rng.integers(0, 2, N_ENVS)
        a = wrapped.step(actions)
        b = per_env.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
        assert a[1].dtype == np.float64
        env_rew = a[4]["original_env_rew"]
        mask = a[4]["_original_env_rew"]
        assert env_rew.shape == (N_ENVS,) and mask.all() and not mask.flags.writeable
        ended = np.logical_or(a[2], a[3])
        want = b[4].get("original_env_rew", np.zeros(N_ENVS)).copy()
        if mode is AutoresetMode.SAME_STEP and ended.any():  # the step's info is final_info
            want[ended] = b[4]["final_info"]["original_env_rew"][ended]
        np.testing.assert_array_equal(env_rew, want)
        boundaries += int(ended.sum())
        if mode is AutoresetMode.SAME_STEP and ended.any():
            # The reward is R(final obs), not R(reset obs).
            i = int(np.flatnonzero(ended)[0])
            final = a[4]["final_obs"][i]
            assert a[1][i] == pytest.approx(float(model(final[None], np.eye(2)[[actions[i]]])[0]))
        if mode is AutoresetMode.DISABLED and ended.any():
            wrapped.reset(options={"reset_mask": ended})
            per_env.reset(options={"reset_mask": ended})
    assert boundaries >= 4  # the test crossed episode boundaries


def test_vector_next_step_reset_step_gets_zero(cheetah_model):
    envs = LearnedRewardVectorWrapper(
        gym.make_vec("HalfCheetah-v5", 2, max_episode_steps=2), cheetah_model
    )
    envs.reset(seed=0)
    a = np.zeros((2, 6), np.float32)
    rewards = [envs.step(a)[1] for _ in range(3)]
    assert (rewards[0] != 0).all() and (rewards[1] != 0).all()
    np.testing.assert_array_equal(rewards[2], [0.0, 0.0])  # the autoreset step
    assert (envs.step(a)[1] != 0).all()


def test_vector_rewards_are_the_single_env_rewards_on_numpy(cheetah_model):
    """On the numpy backend both wrappers compute in float64: the same rewards."""
    model = RewardModel.load(cheetah_model)
    assert model.backend == "numpy"
    envs = LearnedRewardVectorWrapper(gym.make_vec("HalfCheetah-v5", 2), model)
    singles = [LearnedRewardWrapper(gym.make("HalfCheetah-v5"), model) for _ in range(2)]
    envs.reset(seed=[3, 4])
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    rng = np.random.default_rng(0)
    previous = None
    for _ in range(5):
        a = rng.uniform(-1, 1, (2, 6)).astype(np.float32)
        rewards = envs.step(a)[1]
        want = [env.step(a[i])[1] for i, env in enumerate(singles)]
        np.testing.assert_allclose(rewards, want, rtol=1e-12, atol=0)
        assert previous is None or not np.shares_memory(rewards, previous)  # a new array
        previous = rewards


def test_vector_dict_observations(make_onnx):
    space = DictEnv.observation_space
    w = np.arange(1.0, 6.0)
    model = RewardModel.load(make_onnx(obs_dim=5, obs_space=space, weights=w, tanh=False))
    envs = LearnedRewardVectorWrapper(SyncVectorEnv([DictEnv, DictEnv]), model)
    single = LearnedRewardWrapper(DictEnv(), model)
    envs.reset(seed=0)
    single.reset(seed=0)
    for _ in range(3):
        _, rewards, *_ = envs.step(np.zeros((2, 1), np.float32))
        _, rew, *_ = single.step(np.zeros(1, np.float32))
        np.testing.assert_allclose(rewards, [rew, rew])


@pytest.mark.parametrize(
    "space",
    [
        spaces.Box(-1, 1, (2, 3)),
        spaces.Dict({"b": spaces.Box(0, 1, (2,)), "a": spaces.Box(0, 1, (1, 2))}),
        spaces.Dict({"x": spaces.Discrete(3), "y": spaces.Box(0, 1, (2,))}),
        spaces.Tuple((spaces.Discrete(2), spaces.Box(0, 1, (2,)))),
        spaces.MultiDiscrete([2, 3]),
    ],
)
def test_batch_flattener_matches_spaces_flatten(space):
    n = 4
    batched = gym.vector.utils.batch_space(space, n)
    batched.seed(0)
    batch = batched.sample()
    got = _batch_flattener(space, n)(batch)
    want = np.stack([spaces.flatten(space, x) for x in gym.vector.utils.iterate(batched, batch)])
    np.testing.assert_array_equal(got, want)


def test_vector_bad_arguments(cheetah_model):
    with pytest.raises(TypeError, match=r"`env` should be a gymnasium.vector.VectorEnv"):
        LearnedRewardVectorWrapper(gym.make("HalfCheetah-v5"), cheetah_model)
    with pytest.raises(ValueError, match=r"expects observations"):
        LearnedRewardVectorWrapper(gym.make_vec("Hopper-v5", 2), cheetah_model)
    envs = gym.make_vec("HalfCheetah-v5", 2)
    envs.metadata = {**envs.metadata, "autoreset_mode": "sometimes"}
    with pytest.raises(ValueError, match=r"`env.metadata\['autoreset_mode'\]` should be one of"):
        LearnedRewardVectorWrapper(envs, cheetah_model)


def test_vector_async(cheetah_model):
    envs = LearnedRewardVectorWrapper(
        gym.make_vec("HalfCheetah-v5", 2, vectorization_mode="async"), cheetah_model
    )
    try:
        envs.reset(seed=0)
        obs, rewards, *_ = envs.step(np.zeros((2, 6), np.float32))
        np.testing.assert_allclose(rewards, envs.reward_model(obs), rtol=1e-6)
    finally:
        envs.close()


class GridEnv(gym.Env):
    """A 2-D Box observation, to check flattening of a multi-dimensional Box."""

    observation_space = spaces.Box(0, 1, (2, 2), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full((2, 2), 0.5, np.float32), {}

    def step(self, action):
        return np.array([[0, 1], [0.5, 0.25]], np.float32), 0.0, False, False, {}


def test_multidimensional_box_is_flattened(make_onnx):
    w = np.array([1.0, 2.0, 3.0, 4.0])
    path = make_onnx(obs_dim=4, obs_space=GridEnv.observation_space, weights=w, tanh=False)
    env = LearnedRewardWrapper(GridEnv(), path)
    env.reset()
    assert env.step(0)[1] == pytest.approx(2 + 1.5 + 1.0)
    envs = LearnedRewardVectorWrapper(SyncVectorEnv([GridEnv, GridEnv]), path)
    envs.reset()
    np.testing.assert_allclose(envs.step(np.zeros(2, int))[1], [4.5, 4.5])
