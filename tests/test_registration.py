"""Tests of gym_drex/registration.py."""

from __future__ import annotations

import json
import subprocess
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from gym_drex.registration import make_env, make_registered_vector_env, register_models
from gym_drex.reward_model import RewardModel
from gym_drex.wrappers import LearnedRewardVectorWrapper, LearnedRewardWrapper

CHEETAH = "DREX-TestCheetah-v0"
REPO_TESTS = str(Path(__file__).resolve().parent)
HOPPER = "DREX-TestHopper-v0"


@pytest.fixture
def store(model_store):
    model_store.add("cheetah", model_id=CHEETAH, env_id="HalfCheetah-v5", obs_dim=17)
    model_store.add(
        "hopper",
        model_id=HOPPER,
        env_id="Hopper-v5",
        obs_dim=11,
        env_kwargs={"terminate_when_unhealthy": False},
    )
    assert sorted(model_store.register()) == [CHEETAH, HOPPER]
    return model_store


def _wrapper_chain(env):
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


def test_make_registered_id(store):
    env = gym.make(CHEETAH)
    assert isinstance(env.unwrapped, gym.envs.mujoco.half_cheetah_v5.HalfCheetahEnv)
    chain = _wrapper_chain(env)
    assert chain.count("TimeLimit") == 1 and "LearnedRewardWrapper" in chain
    assert env.spec.id == CHEETAH and env.spec.max_episode_steps == 1000
    json.loads(env.spec.to_json())
    again = gym.make(env.spec)
    assert again.spec.id == CHEETAH and _wrapper_chain(again) == chain
    model = env.get_wrapper_attr("reward_model")
    assert model.path == store.models_dir / "cheetah"
    obs, _ = env.reset(seed=0)
    obs, rew, _, _, info = env.step(env.action_space.sample())
    assert rew == pytest.approx(float(model(obs[None])[0]), abs=1e-7)
    assert "original_env_rew" in info


def test_time_limit_can_be_changed(store):
    for steps in (3, 1500):
        env = gym.make(CHEETAH, max_episode_steps=steps)
        assert _wrapper_chain(env).count("TimeLimit") == 1
        env.reset(seed=0)
        t, truncated = 0, False
        while not truncated and t < 3:
            *_, truncated, _ = env.step(env.action_space.sample())
            t += 1
        assert truncated == (steps == 3)


def test_card_env_kwargs_and_overrides_reach_base_env(store):
    assert gym.make(HOPPER).unwrapped._terminate_when_unhealthy is False  # from the card
    env = gym.make(HOPPER, terminate_when_unhealthy=True, healthy_reward=2.0)
    assert env.unwrapped._terminate_when_unhealthy is True
    assert env.unwrapped._healthy_reward == 2.0
    assert env.spec.kwargs["healthy_reward"] == 2.0


def test_reward_model_override(store, make_onnx):
    other = make_onnx("other.onnx", obs_dim=17, weights=np.ones(17), tanh=False)
    env = gym.make(CHEETAH, reward_model=str(other))
    assert env.get_wrapper_attr("reward_model").path == other
    with pytest.raises(ValueError, match=r"expects observations .*'shape': \[3\]"):
        gym.make(CHEETAH, reward_model=str(make_onnx(obs_dim=3)))


def test_a_bad_reward_model_override_names_the_argument(store, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"`reward_model` should .*'nope' does not exist"):
        gym.make(CHEETAH, reward_model="nope")
    with pytest.raises(TypeError, match=r"`reward_model` should be .* Received int: 3"):
        gym.make(CHEETAH, reward_model=3)
    with pytest.raises(FileNotFoundError, match=r"`reward_model` should be"):
        gym.make_vec(CHEETAH, 2, reward_model=str(tmp_path / "missing.onnx"))


def test_misspelt_id_gets_gymnasium_suggestion(store):
    with pytest.raises(gym.error.NameNotFound, match=r"Did you mean: `DREX-TestCheetah`"):
        gym.make("DREX-TestCheetahh-v0")
    with pytest.raises(gym.error.VersionNotFound, match=r"v1.*doesn't exist"):
        gym.make("DREX-TestCheetah-v1")


def test_make_vec_uses_one_batched_wrapper(store):
    envs = gym.make_vec(CHEETAH, num_envs=2)
    assert isinstance(envs, LearnedRewardVectorWrapper)
    envs.reset(seed=0)
    obs, rewards, *_ = envs.step(envs.action_space.sample())
    np.testing.assert_allclose(rewards, envs.reward_model(obs), rtol=1e-6)
    sync = gym.make_vec(CHEETAH, num_envs=2, vectorization_mode="sync")
    assert isinstance(sync.envs[0], gym.Wrapper) and sync.envs[0].spec.max_episode_steps == 1000
    with pytest.raises(ValueError, match=r"`base_vectorization_mode` should be 'sync' or 'async'"):
        make_registered_vector_env(
            num_envs=2,
            base_env_id="HalfCheetah-v5",
            reward_model=store.models_dir / "cheetah",
            base_vectorization_mode="threads",
        )


def test_make_vec_reaches_the_base_vector_env(store):
    """``gym.make_vec`` passes only kwargs to a vector entry point: the base_ names."""
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode

    envs = gym.make_vec(CHEETAH, num_envs=2, base_vectorization_mode="async",
                        base_vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})  # fmt: skip
    try:
        assert isinstance(envs, LearnedRewardVectorWrapper)
        assert isinstance(envs.env, AsyncVectorEnv)
        assert envs.autoreset_mode is AutoresetMode.SAME_STEP
        envs.reset(seed=0)
        obs, rewards, *_ = envs.step(envs.action_space.sample())
        np.testing.assert_allclose(rewards, envs.reward_model(obs), rtol=1e-6)
    finally:
        envs.close()


def test_a_module_base_env_keeps_one_time_limit(model_store, python, tmp_path):
    """A ``module:EnvId`` base: the limit comes from the card without importing the
    module at ``import gym_drex``; ``max_episode_steps`` then lengthens episodes."""
    base = "drex_test_envs:DrexTestNoisyPendulum-v0"
    new = model_store.add("new", model_id="DREX-TestModuleNew-v0", env_id=base, obs_dim=3)
    card = json.loads((new / "card.json").read_text())
    (new / "card.json").write_text(json.dumps({**card, "max_episode_steps": 200}))
    env = {**model_store.env, "PYTHONPATH": f"{model_store.env['PYTHONPATH']}:{REPO_TESTS}"}
    code = "import sys, gym_drex; print('drex_test_envs' in sys.modules)"
    out = subprocess.run([python, "-c", code], env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.split() == ["False"], out.stderr  # the card's limit needs no import
    model_store.add("old", model_id="DREX-TestModuleOld-v0", env_id=base, obs_dim=3)  # no limit
    code = """
import gymnasium as gym, gym_drex
print(gym.spec("DREX-TestModuleNew-v0").max_episode_steps)
print(gym.spec("DREX-TestModuleOld-v0").max_episode_steps)  # an older card: imported
for i in ("DREX-TestModuleNew-v0", "DREX-TestModuleOld-v0"):
    env = gym.make(i, max_episode_steps=250)
    chain, e = [], env
    while isinstance(e, gym.Wrapper):
        chain.append(type(e).__name__)
        e = e.env
    env.reset(seed=0)
    for t in range(1, 300):
        *_, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            break
    print(chain.count("TimeLimit"), t, trunc, env.spec.max_episode_steps)
"""
    out = subprocess.run([python, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:4] == ["200", "200", "1 250 True 250", "1 250 True 250"]


def test_register_models_names_a_bad_dirs_argument(store):
    with pytest.raises(TypeError, match=r"`dirs` should be a list of model folders. Received"):
        register_models(str(store.models_dir / "cheetah"))


def test_make_env_wraps_any_env(cheetah_model):
    env = make_env("HalfCheetah-v5", reward_model=cheetah_model, ctrl_cost_weight=0.5)
    assert isinstance(env, LearnedRewardWrapper)
    assert env.unwrapped._ctrl_cost_weight == 0.5
    env = make_env("HalfCheetah-v5", reward_model=RewardModel.load(cheetah_model))
    assert env.reward_model.path == cheetah_model
    with pytest.raises(ValueError, match=r"'Hopper-v5' has `observation_space`"):
        make_env("Hopper-v5", reward_model=cheetah_model)


def test_register_again_is_quiet(store):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert {CHEETAH, HOPPER} <= set(register_models())


def test_foreign_id_is_left_alone(model_store):
    model_store.add("cart", model_id="CartPole-v1", env_id="CartPole-v1", obs_dim=4)
    with pytest.warns(UserWarning, match=r"asks for id 'CartPole-v1', which another package"):
        assert "CartPole-v1" not in model_store.register()
    assert gym.spec("CartPole-v1").entry_point != "gym_drex.registration:make_registered_env"


def test_register_explicit_dirs(tmp_path, model_store):
    from gym_drex.testing import write_model_folder

    folder = write_model_folder(tmp_path / "x", model_id="DREX-TestExplicit-v0")
    try:
        assert register_models([folder]) == ["DREX-TestExplicit-v0"]
    finally:
        gym.registry.pop("DREX-TestExplicit-v0", None)
    with pytest.raises(FileNotFoundError, match=r"`dirs` should hold model folders"):
        register_models([tmp_path])


def test_user_model_shadows_bundled(model_store, monkeypatch, tmp_path):
    from gym_drex import store as store_mod
    from gym_drex.testing import write_model_folder

    bundled = tmp_path / "bundled"
    write_model_folder(bundled / "a", model_id=CHEETAH, obs_dim=17)
    monkeypatch.setattr(store_mod, "bundled_models_dir", lambda: bundled)
    user = model_store.add("b", model_id=CHEETAH, obs_dim=17)
    assert model_store.register() == [CHEETAH, CHEETAH]
    assert gym.spec(CHEETAH).kwargs["reward_model"] == str(user)


def test_bad_card_is_skipped_with_warning(model_store):
    folder = model_store.add("broken", model_id="DREX-TestBroken-v0")
    (folder / "card.json").write_text('{"id": 3}')
    with pytest.warns(UserWarning, match=r"Skipping model folder .*should have a non-empty"):
        assert "DREX-TestBroken-v0" not in model_store.register()


_FRESH = """
import json, sys
import gymnasium as gym
assert "gym_drex" not in sys.modules
env = gym.make("gym_drex:DREX-TestCheetah-v0")
obs, _ = env.reset(seed=0)
obs, rew, term, trunc, info = env.step(env.action_space.sample())
envs = gym.make_vec("DREX-TestCheetah-v0", num_envs=2)
envs.reset(seed=0)
envs.step(envs.action_space.sample())
print(json.dumps({"torch": "torch" in sys.modules, "rew": rew,
                  "orig": info["original_env_rew"], "type": type(env.unwrapped).__name__}))
"""


def test_gym_drex_prefix_in_fresh_interpreter_without_torch(store, python, tmp_path):
    out = subprocess.run(
        [python, "-c", _FRESH],
        env=store.env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["type"] == "HalfCheetahEnv" and isinstance(result["rew"], float)
    assert result["torch"] is False


@pytest.mark.expensive  # ~10 s: two spawned workers import torch
def test_sb3_ppo_with_subproc_workers(store):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "spawn": fresh interpreters that know gym_drex only through the "gym_drex:" id.
    venv = make_vec_env(
        f"gym_drex:{CHEETAH}",
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "spawn"},
    )
    try:
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=64,
            batch_size=64,
            n_epochs=1,
            seed=0,
            device="cpu",
            policy_kwargs={"net_arch": [16]},
        )
        model.learn(256)
        assert model.num_timesteps >= 256
    finally:
        venv.close()
