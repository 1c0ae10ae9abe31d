"""gym_drex.fit.offset: the constant added to the trained reward, rule by rule."""

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest

from gym_drex.fit import offset
from gym_drex.fit.checks import FitWarning


def _offset_case(after_value: float, noisy: tuple[float, float] = (0.2, 0.2)):
    """Two rollouts of R(s') = s'[0]: before each one's termination at step 2 the
    states score 0.5 (level 0) and ``noisy`` (level 0.9); after it, ``after_value``."""
    import torch

    from gym_drex.fit.preferences import SnippetBank
    from gym_drex.fit.reward_net import RewardEnsemble, RewardNet
    from gym_drex.fit.rollouts import Rollout

    net = RewardNet(1, hidden=(), output="linear")
    with torch.no_grad():
        net.net[0].weight.fill_(1.0), net.net[0].bias.fill_(0.0)
    rollouts = []
    for level, (a, b) in ((0.0, (0.5, 0.5)), (0.9, noisy)):
        obs = np.array([[0.0], [a], [b], [after_value], [after_value]], np.float32)
        rollouts.append(Rollout(obs, np.zeros((4, 1)), np.zeros(4), level, 4, ended=2))
    return RewardEnsemble([net]), SnippetBank(rollouts), rollouts


def test_absorbing_offset_is_minus_the_mean_after_termination():
    reward, bank, rollouts = _offset_case(after_value=0.1)
    info = offset._offset(reward, bank, "linear", "absorbing", rollouts)
    assert info["rule"] == "absorbing" and info["value"] == pytest.approx(-0.1)
    # the noisier rollout scores 0.2 - 0.1 a step before its termination: ending costs
    assert info["noisier_half_before_termination"] == pytest.approx(0.1)


def test_absorbing_offset_falls_back_where_ending_an_episode_would_pay():
    """If the noisier rollouts score below their post-termination states, a poor policy
    gains by ending episodes (PPO on Walker2d fell at once): the floor rule instead."""
    reward, bank, rollouts = _offset_case(after_value=0.3)
    with pytest.warns(FitWarning, match="ending an episode would pay: using offset='floor'"):
        info = offset._offset(reward, bank, "linear", "absorbing", rollouts)
    assert info["rule"] == "floor" and info["value"] == pytest.approx(-0.2)  # minus the min
    assert info["noisier_half_before_termination"] == pytest.approx(-0.1)
    with pytest.warns(FitWarning, match="using offset='floor'"):
        assert offset._offset(reward, bank, "tanh", "absorbing", rollouts)["value"] == 1.0


def test_lifted_offset_raises_the_constant_only_as_far_as_the_guard_needs(recwarn):
    """Offset "lifted" where the absorbing guard fires: not +1 but the absorbing
    constant raised until the noisier rollout scores LIFT_MARGIN of its std a step."""
    reward, bank, rollouts = _offset_case(after_value=0.3, noisy=(0.1, 0.3))
    info = offset._offset(reward, bank, "tanh", "lifted", rollouts)
    least = offset.LIFT_MARGIN * 0.1  # the noisy rollout's rewards: mean 0.2, std 0.1
    assert info["rule"] == "lifted" and info["value"] == pytest.approx(-0.2 + least)
    assert info["absorbing"] == pytest.approx(-0.3) and info["guard"] == pytest.approx(-0.1)
    assert info["noisier_half_before_termination"] == pytest.approx(least)
    assert info["start"] is None and info["floor"] == 1.0
    assert not [w for w in recwarn if "offset" in str(w.message)]  # no fallback, no warning
    # A linear net's floor, minus the smallest reward on the rollouts (0.1), caps it.
    linear = offset._offset(reward, bank, "linear", "lifted", rollouts)
    assert linear["value"] == pytest.approx(-0.2 + least) and linear["floor"] == pytest.approx(-0.1)
    capped = offset._offset(reward, bank, "linear", "lifted", rollouts, start=-5.0)
    assert capped["value"] == pytest.approx(-0.1)


def test_lifted_offset_keeps_an_absorbing_constant_that_passes_both_tests():
    reward, bank, rollouts = _offset_case(after_value=0.1, noisy=(0.1, 0.3))
    absorbing = offset._offset(reward, bank, "tanh", "absorbing", rollouts)
    for start in (None, 0.5):  # 0.5 - 0.1: the start states already score the margin
        kept = offset._offset(reward, bank, "tanh", "lifted", rollouts, start=start)
        assert kept["rule"] == "absorbing" and kept["value"] == absorbing["value"]


def test_lifted_offset_lifts_the_constant_for_a_starting_policy():
    """A starting policy's states (raw score ``start``) are lifted to the margin, and
    the constant never goes above the floor."""
    reward, bank, rollouts = _offset_case(after_value=0.1, noisy=(0.1, 0.3))
    least = offset.LIFT_MARGIN * 0.1
    info = offset._offset(reward, bank, "tanh", "lifted", rollouts, start=-0.5)
    assert info["rule"] == "lifted" and info["value"] == pytest.approx(0.5 + least)
    assert info["start"] == pytest.approx(least) and info["absorbing"] == pytest.approx(-0.1)
    high = offset._offset(reward, bank, "tanh", "lifted", rollouts, start=-5.0)
    assert high["value"] == 1.0 and high["start"] == pytest.approx(-4.0)  # capped at +1


def test_lifted_offset_without_noisier_steps_before_termination_falls_back():
    """Where the noisier rollouts end at once there is nothing to lift by: the floor,
    warned, as with "absorbing" (not a NaN constant)."""
    reward, bank, rollouts = _offset_case(after_value=0.1)
    rollouts[1] = dataclasses.replace(rollouts[1], ended=0)
    for rule in ("lifted", "absorbing"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no mean of an empty slice
            with pytest.warns(FitWarning, match=f"`offset` '{rule}': the noisier half of "
                                                 "the rollouts ends before any step"):  # fmt: skip
                info = offset._offset(reward, bank, "tanh", rule, rollouts, start=0.0)
        assert info == {"rule": "floor", "value": 1.0}


def test_start_score_is_the_lower_of_the_reset_pose_and_zero_actions():
    """What the lift reads: the raw reward (no offset) of the reset pose held and the
    zero-action rollout, the lower of the two; None without a Box action space."""
    import torch

    from gym_drex.fit.report import idle_scores
    from gym_drex.fit.reward_net import RewardEnsemble, RewardNet

    net = RewardNet(3, hidden=(), output="linear")  # Pendulum: R = cos(angle) - 2
    with torch.no_grad():
        net.net[0].weight.copy_(torch.tensor([[1.0, 0.0, 0.0]])), net.net[0].bias.fill_(-2.0)
    reward = RewardEnsemble([net], offset=7.0)  # the offset is not read
    env = gym.make("Pendulum-v1")
    got = offset._start_score(reward, "Pendulum-v1", {}, False)
    idle = idle_scores(lambda o, a: o[:, 0] - 2.0, env, np.zeros((1, 3), np.float32), seed=0)
    assert got == pytest.approx(min(idle["reset_pose"], idle["zero_action"]), abs=1e-6)
    env.close()
    cart = gym.make("CartPole-v1")
    two = RewardEnsemble([RewardNet(4, hidden=(), output="linear")])
    assert offset._start_score(two, "CartPole-v1", {}, False) is None
    cart.close()


def test_apply_offset_sets_the_rule_that_the_config_names():
    """The drex preset keeps the raw output; a rule sets ``reward.offset``."""
    from gym_drex.fit.config import FitConfig

    reward, bank, rollouts = _offset_case(after_value=0.1)
    cfg = FitConfig.drex(horizon=50)
    assert offset.apply_offset(reward, bank, rollouts, cfg, "Pendulum-v1", {}) == {"rule": "none"}
    assert float(reward.offset) == 0.0
    info = offset.apply_offset(reward, bank, rollouts, FitConfig(offset="absorbing"),
                               "Pendulum-v1", {})  # fmt: skip
    assert info["rule"] == "absorbing" and float(reward.offset) == pytest.approx(-0.1)
