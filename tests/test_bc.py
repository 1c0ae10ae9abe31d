"""Tests for gym_drex.fit.bc: behaviour cloning and input standardisation."""

import numpy as np
import pytest
from gymnasium.spaces import Box, Discrete

from gym_drex.fit.bc import input_stats, train_bc
from gym_drex.fit.config import FitConfig


def test_input_stats_gives_unit_scale_to_dims_that_do_not_move():
    g = np.random.default_rng(0)
    x = np.c_[g.normal(0, 2, 500), np.zeros(500), np.full(500, 3.5), g.normal(0, 1e-3, 500)]
    x = x.astype(np.float32)
    mean, scale = input_stats(x)
    np.testing.assert_array_equal(mean, x.mean(0))
    # moving dims: the std plus 1e-6, as fits have always used (their bytes stay)
    np.testing.assert_array_equal(scale[[0, 3]], x.std(0)[[0, 3]] + np.float32(1e-6))
    assert scale[1] == 1 and scale[2] == 1
    assert scale.dtype == np.float32 and mean.dtype == np.float32


def _cloned(obs, acts, act_space, **kw):
    return train_bc(obs, acts, Box(-np.inf, np.inf, (obs.shape[1],)), act_space,
                    FitConfig(**{"bc_max_epochs": 30, **kw}))  # fmt: skip


def test_bc_policy_stays_sane_when_a_dim_constant_in_the_demos_moves():
    # Ant's contact forces are 0 in every demo step; before, their scale was 1e-6,
    # so a force of 1 at play time was a million-std input to the policy
    g = np.random.default_rng(1)
    obs = np.c_[g.normal(size=(400, 2)), np.zeros(400)].astype(np.float32)
    acts = np.tanh(obs[:, :1]).astype(np.float32)
    policy = _cloned(obs, acts, Box(-1, 1, (1,))).policy
    assert policy.obs_std[2].item() == 1.0
    probe = np.array([[0.5, -0.2, 0.0], [0.5, -0.2, 1.0]], np.float32)
    a = policy.act(probe)
    assert abs(float(a[0, 0] - a[1, 0])) < 0.5


def test_train_bc_learns_a_discrete_policy_and_keeps_the_best_epoch():
    g = np.random.default_rng(2)
    obs = g.normal(size=(600, 2)).astype(np.float32)
    acts = (obs[:, 0] > 0).astype(np.int64) + 3  # Discrete(2, start=3)
    res = _cloned(obs, acts, Discrete(2, start=3))
    pred = res.policy.act(obs)
    assert set(np.unique(pred)) <= {3, 4}
    assert np.mean(pred == acts) > 0.95
    assert 1 <= res.epochs <= 30 and np.isfinite(res.val_loss)


def test_train_bc_refuses_fewer_than_two_transitions():
    with pytest.raises(ValueError, match="at least 2 transitions"):
        _cloned(np.zeros((1, 2), np.float32), np.zeros((1, 1), np.float32), Box(-1, 1, (1,)))


def test_train_bc_reads_the_method_and_the_seed():
    """The preset's net (2x256), its validation split (a tenth), and the config's seed
    for the split and the shuffling: the same config gives the same policy."""
    import torch

    g = np.random.default_rng(3)
    obs = g.normal(size=(300, 2)).astype(np.float32)
    acts = np.tanh(obs[:, :1]).astype(np.float32)
    runs = []
    for seed in (0, 0, 1):
        torch.manual_seed(0)
        runs.append(_cloned(obs, acts, Box(-1, 1, (1,)), seed=seed, bc_max_epochs=3))
    sizes = [m.out_features for m in runs[0].policy.net if isinstance(m, torch.nn.Linear)]
    assert sizes == [256, 256, 1] and runs[0].epochs == 3
    assert runs[0].val_loss == runs[1].val_loss != runs[2].val_loss
