import gymnasium as gym
import numpy as np
import pytest

from gym_drex.fit.config import FitConfig
from gym_drex.fit.rollouts import (
    collect_rollouts,
    make_rollout_env,
    noisy_rollouts,
    still_pose_rollouts,
)

FIXED = FitConfig(noise="epsilon", horizon=200)  # improved: fixed-horizon rollouts
VARIABLE = FitConfig(preset="drex", horizon=200)  # drex: episodes end on termination


def zeros(n_act):
    return lambda o: np.zeros((len(o), n_act), np.float32)


def test_fixed_horizon_turns_off_unhealthy_termination():
    env = make_rollout_env("Hopper-v5", horizon=300, fixed_horizon=True)
    assert env.unwrapped._terminate_when_unhealthy is False
    assert env.spec.max_episode_steps == 300
    # The user's own choice wins.
    env = make_rollout_env("Hopper-v5", horizon=300, fixed_horizon=True,
                           env_kwargs={"terminate_when_unhealthy": True})  # fmt: skip
    assert env.unwrapped._terminate_when_unhealthy is True


def test_fixed_horizon_hopper_runs_the_whole_horizon():
    (r,) = collect_rollouts("Hopper-v5", zeros(3), [0.9], FIXED, seed=0)
    assert r.length == 200 and r.obs.shape == (201, 11)


def test_fixed_horizon_records_where_the_standard_env_would_have_ended():
    """Same seed and noise: the fixed-horizon rollout's ``ended`` is the step at which
    the variable-horizon (standard) episode terminates."""
    (fixed,) = collect_rollouts("Hopper-v5", zeros(3), [0.9], FIXED, seed=0)
    (real,) = collect_rollouts("Hopper-v5", zeros(3), [0.9], VARIABLE, seed=0)
    assert fixed.ended is not None and fixed.ended == real.length < 200
    np.testing.assert_array_equal(fixed.obs[: real.length + 1], real.obs)
    assert real.ended is None  # variable horizon: the episode itself ended
    (run,) = collect_rollouts("HalfCheetah-v5", zeros(6), [0.9], FIXED, seed=0)
    assert run.ended is None  # no termination condition to pass


def test_variable_horizon_ends_with_the_episode():
    (r,) = collect_rollouts("Hopper-v5", zeros(3), [0.9], VARIABLE, seed=0)
    assert r.length < 200
    assert r.obs.shape == (r.length + 1, 11) and r.acts.shape == (r.length, 3)


def test_absorbing_padding_for_envs_without_the_option():
    # CartPole has no terminate_when_unhealthy: pad with the last observation.
    act = lambda o: np.zeros(len(o), np.int64)  # noqa: E731  (always push left: falls fast)
    (r,) = collect_rollouts("CartPole-v1", act, [0.0], FitConfig(noise="epsilon", horizon=100),
                            seed=0)  # fmt: skip
    assert r.length < 100
    assert r.obs.shape == (101, 4)
    assert np.all(r.obs[r.length :] == r.obs[r.length])
    assert np.all(r.true_rews[r.length :] == 0)
    assert r.ended is None  # padded, not watched: the offset keeps its floor here


def test_rollouts_are_seeded():
    cfg = FitConfig(noise="gaussian", horizon=50)
    a = collect_rollouts("Pendulum-v1", zeros(1), [0.1, 0.5, 0.9], cfg, seed=3)
    b = collect_rollouts("Pendulum-v1", zeros(1), [0.1, 0.5, 0.9], cfg, seed=3)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.obs, y.obs) and np.array_equal(x.acts, y.acts)
    c = collect_rollouts("Pendulum-v1", zeros(1), [0.1, 0.5, 0.9], cfg, seed=4)
    assert not np.array_equal(a[1].obs, c[1].obs)
    assert collect_rollouts("Pendulum-v1", zeros(1), [], cfg, seed=3) == []


def test_noisy_rollouts_are_the_levels_and_the_held_out_ones_from_other_seeds():
    cfg = FitConfig(noise_levels=3, rollouts_per_level=2, eval_rollouts_per_level=1,
                    horizon=50, noise="gaussian", seed=2)  # fmt: skip
    done = []
    ranked, held_out = noisy_rollouts("Pendulum-v1", zeros(1), cfg, progress=done.append)
    assert [r.level for r in ranked] == [0.0, 0.0, 0.475, 0.475, 0.95, 0.95]
    assert [r.level for r in held_out] == [0.0, 0.475, 0.95]
    assert done == [6, 9]
    env = gym.make("Pendulum-v1")
    obs0, _ = env.reset(seed=2 * 1_000_003 + 1)  # ranked rollout 1: the fit's seed scheme
    np.testing.assert_array_equal(ranked[1].obs[0], obs0)
    obs0, _ = env.reset(seed=2 * 1_000_003 + 500_000)  # held-out rollout 0
    np.testing.assert_array_equal(held_out[0].obs[0], obs0)


def test_still_pose_rollouts_hold_a_reset_pose():
    cfg = FitConfig(rollouts_per_level=2, horizon=50, seed=1)
    rs = still_pose_rollouts("Pendulum-v1", cfg, gym.spaces.Box(-2, 2, (1,)))
    env = gym.make("Pendulum-v1")
    for k, r in enumerate(rs):
        obs0, _ = env.reset(seed=1 * 1_000_003 + 900_000 + k)
        np.testing.assert_array_equal(r.obs, np.tile(obs0, (51, 1)))
        assert r.level == 0.8 and not r.acts.any() and r.length == 50


def test_more_noise_less_return_for_a_good_policy():
    from fit_helpers import pd_action

    act = lambda o: np.stack([pd_action(x) for x in o])  # noqa: E731
    rs = collect_rollouts("Pendulum-v1", act, [0.0] * 3 + [0.9] * 3, FIXED, seed=0)
    good = np.mean([r.true_return for r in rs[:3]])
    bad = np.mean([r.true_return for r in rs[3:]])
    assert good > bad


def test_unknown_env_is_an_error():
    with pytest.raises(gym.error.NameNotFound, match="HalfCheeta.*Did you mean: `HalfCheetah`"):
        collect_rollouts("HalfCheeta-v5", zeros(6), [0.0], FIXED, seed=0)
