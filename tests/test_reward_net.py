"""Tests for gym_drex.training.reward_net: the reward nets and their training."""

import numpy as np
import torch

from gym_drex.training.preferences import SnippetBank, sample_pairs
from gym_drex.training.reward_net import train_reward
from gym_drex.training.rollouts import Rollout


def _bank(constant_dim: bool = False, n_levels=(0.0, 0.0, 0.3, 0.3, 0.9, 0.9), seed=0):
    g = np.random.default_rng(seed)
    rolls = []
    for lv in n_levels:
        obs = g.normal(0, 1, (41, 3)).astype(np.float32)
        obs[:, 0] -= 3 * lv  # less noise, higher first coordinate
        if constant_dim:
            obs[:, 2] = 0.0
        rolls.append(Rollout(obs, np.zeros((40, 1), np.float32), np.zeros(40), lv, 40))
    return SnippetBank(rolls), g


def _train(bank, g, **kw):
    torch.manual_seed(0)
    pk = dict(n_pairs=300, snippet_length=10, margin=0.3)
    tr = sample_pairs(bank.levels, bank.lengths, rng=g, **pk)
    va = sample_pairs(bank.levels, bank.lengths, rng=g, **pk)
    args = dict(snippet_length=10, hidden=(), lr=1e-2, max_epochs=20, patience=2, rng=g)
    return train_reward(bank, tr, va, **{**args, **kw})


def test_a_dim_constant_in_the_rollouts_gets_unit_scale():
    bank, g = _bank(constant_dim=True)
    res = _train(bank, g)
    net = res.reward.nets[0]
    assert net.in_std[2].item() == 1.0 and net.in_std[0].item() > 0.5
    # a later value of that dim moves the reward by what its weight says, not 1e6 times
    x = torch.zeros(2, 3)
    x[1, 2] = 1.0
    r = res.reward(x).detach().numpy().ravel()
    assert abs(r[1] - r[0]) < 1.0


def test_train_reward_learns_the_ranking_and_keeps_the_best_epoch():
    bank, g = _bank()
    res = _train(bank, g, patience=1, max_epochs=20)
    assert res.val_accuracy > 0.9 and res.train_accuracy > 0.9
    losses = [h["val_loss"] for h in res.history]
    assert res.epochs == len(res.history) <= 20
    # the kept epoch is the best one seen (the returned loss is recomputed on it)
    assert abs(res.val_loss - min(losses)) < 1e-5


def test_ensemble_members_train_from_their_own_initialisation():
    bank, g = _bank()
    res = _train(bank, g, ensemble_size=3, hidden=(8,))
    w = [next(n.parameters()).detach().numpy() for n in res.reward.nets]
    assert len(w) == 3 and not np.allclose(w[0], w[1])
