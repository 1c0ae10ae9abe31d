"""Tests for gym_drex.fit.reward_net: the reward nets and their training."""

import numpy as np
import pytest
import torch

from gym_drex.fit.preferences import Pairs, SnippetBank, sample_pairs
from gym_drex.fit.reward_net import RewardEnsemble, RewardNet, _pair_values, train_reward
from gym_drex.fit.rollouts import Rollout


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


def test_a_short_snippet_is_worth_the_steps_it_has():
    rolls = [Rollout(np.full((n + 1, 1), 1.0, np.float32), np.zeros((n, 1)), np.zeros(n), lv, n)
             for n, lv in ((20, 0.0), (5, 0.9))]  # fmt: skip
    bank = SnippetBank(rolls)
    net = RewardNet(1, hidden=(), output="linear")
    with torch.no_grad():
        net.net[0].weight.fill_(0.0)
        net.net[0].bias.fill_(1.0)  # reward 1 a step
    pairs = Pairs(np.array([0]), np.array([3]), np.array([1]), np.array([0]))
    vi, vj = _pair_values(RewardEnsemble([net]), bank, pairs, 10, gamma=1.0)
    assert (vi.item(), vj.item()) == (10.0, 5.0)  # D-REX's length signal, when asked for


def test_each_net_trains_on_its_own_pairs_only():
    bank, g = _bank()
    pk = dict(n_pairs=200, snippet_length=10, margin=0.3)
    a, b, c, d = (sample_pairs(bank.levels, bank.lengths, rng=g, **pk) for _ in range(4))
    va = sample_pairs(bank.levels, bank.lengths, rng=g, **pk)

    def nets(sets):
        torch.manual_seed(0)
        res = train_reward(bank, sets, va, snippet_length=10, ensemble_size=3, hidden=(),
                           lr=1e-2, max_epochs=5, patience=5,
                           rng=np.random.default_rng(1))  # fmt: skip
        assert res.val_accuracy > 0.9
        return [torch.cat([p.detach().ravel() for p in n.parameters()]) for n in res.reward.nets]

    abc, abd = nets([a, b, c]), nets([a, b, d])
    # net k depends on set k alone: change the third set, and only the third net changes
    assert torch.equal(abc[0], abd[0]) and torch.equal(abc[1], abd[1])
    assert not torch.equal(abc[2], abd[2])
    with pytest.raises(ValueError, match=r"one Pairs or 3 \(one per net\) of equal size. "
                                         r"Received sizes \[200, 200\]"):
        train_reward(bank, [a, b], va, snippet_length=10, ensemble_size=3, rng=g)
    with pytest.raises(ValueError, match=r"Received sizes \[200, 200, 20\]"):
        train_reward(bank, (a, b, c.subset(np.arange(20))), va, snippet_length=10,
                     ensemble_size=3, rng=g)  # fmt: skip


def test_decay_biases_false_leaves_the_biases_out_of_the_decay(monkeypatch):
    seen = []
    real = torch.optim.Adam

    def adam(params, **kw):
        opt = real(params, **kw)
        seen.append([(len(grp["params"]), grp["weight_decay"]) for grp in opt.param_groups])
        return opt

    monkeypatch.setattr(torch.optim, "Adam", adam)
    bank, g = _bank()
    _train(bank, g, hidden=(8,), max_epochs=1, weight_decay=0.02)
    _train(bank, g, hidden=(8,), max_epochs=1, weight_decay=0.02, decay_biases=False)
    assert seen[0] == [(4, 0.02)]  # 2 weight matrices, 2 biases, one group
    assert seen[1] == [(2, 0.02), (2, 0.0)]
