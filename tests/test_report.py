"""gym_drex.fit.report: correlations and the idle check."""

import gymnasium as gym
import numpy as np
import pytest

from gym_drex.fit.report import fidelity, idle_scores, pearson, spearman


def test_correlations_of_constant_or_tied_inputs():
    assert np.isnan(pearson(np.ones(4), np.arange(4.0)))
    assert spearman(np.array([1.0, 1, 2]), np.array([1.0, 2, 3])) == pytest.approx(0.866, abs=1e-3)
    f = fidelity(np.array([1.0, 2]), np.array([1.0, 2]), np.array([0.0, 0.0]))
    assert f["n_trajectories"] == 2 and len(f["per_level"]) == 1


def test_idle_zero_action_rollout_stops_where_the_env_terminates():
    """Hopper with zero actions falls before 200 steps; the rollout ends there, and the
    reward sees the action closest to zero when it reads actions."""
    seen_acts = []

    def reward(obs, act):
        seen_acts.append(act)
        return obs[:, 0]  # the torso's height

    env = gym.make("Hopper-v5")
    demos = np.full((5, 11), 1.25, np.float32)
    s = idle_scores(reward, env, demos, np.zeros((5, 3), np.float32), uses_action=True)
    assert 0 < s["zero_action_steps"] < 200
    assert s["reset_pose"] == pytest.approx(1.25, abs=0.01)  # the reset height
    assert s["zero_action"] < s["reset_pose"]  # it sinks as it falls
    assert s["ratio"] == pytest.approx(s["reset_pose"] / 1.25)
    assert all(a is not None and not a.any() for a in seen_acts[:2])


def test_idle_null_action_is_clipped_into_the_box():
    env = gym.make("MountainCarContinuous-v0")
    env = gym.wrappers.RescaleAction(env, np.float32(0.5), np.float32(1.0))  # 0 not allowed
    acts = []
    s = idle_scores(lambda o, a: acts.append(a) or np.ones(len(o)), env,
                    np.zeros((3, 2), np.float32), np.zeros((3, 1), np.float32),
                    uses_action=True, steps=3)  # fmt: skip
    assert acts[0].tolist() == [[0.5]] and s["demos"] == 1.0


def test_idle_has_no_answer_without_a_box_action_space():
    assert idle_scores(lambda o, a: o[:, 0], gym.make("CartPole-v1"), np.zeros((2, 4))) is None


def test_idle_ratio_needs_a_positive_demo_reward():
    s = idle_scores(lambda o, a: -np.ones(len(o)), gym.make("Pendulum-v1"),
                    np.zeros((2, 3), np.float32), steps=2)  # fmt: skip
    assert s["demos"] == -1.0 and s["ratio"] is None


def test_idle_needs_demo_actions_when_the_reward_reads_actions():
    with pytest.raises(ValueError, match="`demo_acts` is needed"):
        idle_scores(lambda o, a: o[:, 0], gym.make("Pendulum-v1"), np.zeros((2, 3)),
                    uses_action=True)  # fmt: skip


@pytest.mark.parametrize("steps", [0, -1, 2.0, True])
def test_idle_steps_must_be_a_positive_integer(steps):
    with pytest.raises(ValueError, match=r"`steps` should be a positive integer"):
        idle_scores(lambda o, a: o[:, 0], gym.make("Pendulum-v1"), np.zeros((2, 3)), steps=steps)
