"""Tests for gym_drex.fit.reward_net: the reward nets and their training."""

import numpy as np
import pytest
import torch

from gym_drex.fit.config import FitConfig
from gym_drex.fit.preferences import Pairs, SnippetBank, sample_pairs
from gym_drex.fit.reward_net import RewardEnsemble, RewardNet, _pair_values, train_reward
from gym_drex.fit.rollouts import Rollout


def _bank(constant_dim: bool = False, n_levels=(0.0, 0.0, 0.3, 0.3, 0.9, 0.9), seed=0):
    g = np.random.default_rng(seed)
    rolls = []
    for lv in n_levels:
        obs = g.normal(0, 1, (61, 3)).astype(np.float32)
        obs[:, 0] -= 3 * lv  # less noise, higher first coordinate
        if constant_dim:
            obs[:, 2] = 0.0
        rolls.append(Rollout(obs, np.zeros((60, 1), np.float32), np.zeros(60), lv, 60))
    return SnippetBank(rolls), g


def _pairs(bank, g, n=300):
    return sample_pairs(bank.levels, bank.lengths, n_pairs=n, snippet_length=50, margin=0.3,
                        rng=g, short="drop")  # fmt: skip


def _train(bank, g, config=None, train=None):
    torch.manual_seed(0)
    cfg = config or FitConfig(reward_max_epochs=20)
    return train_reward(bank, train or _pairs(bank, g), _pairs(bank, g), cfg)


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
    res = _train(bank, g)
    assert res.val_accuracy > 0.9 and res.train_accuracy > 0.9
    losses = [h["val_loss"] for h in res.history]
    assert res.epochs == len(res.history) <= 20
    # the kept epoch is the last that beat the best by the method's min_delta (1e-3); the
    # returned loss is recomputed on it
    assert min(abs(res.val_loss - v) for v in losses) < 1e-5
    assert res.val_loss <= min(losses) + 1e-3


def test_the_presets_nets():
    """improved: one linear tanh net on standardised inputs; drex: three 2x256 MLPs with
    a linear output and no standardisation, each from its own initialisation."""
    bank, g = _bank()
    imp = _train(bank, g, FitConfig(reward_max_epochs=1)).reward
    (net,) = imp.nets
    assert net.output == "tanh" and len(net.net) == 1 and net.in_std[0].item() != 1.0
    base = _train(bank, g, FitConfig.drex(reward_max_epochs=1)).reward
    assert len(base.nets) == 3 and all(n.output == "linear" for n in base.nets)
    sizes = [m.out_features for m in base.nets[0].net if isinstance(m, torch.nn.Linear)]
    assert sizes == [256, 256, 1] and torch.all(base.nets[0].in_std == 1)
    w = [next(n.parameters()).detach().numpy() for n in base.nets]
    assert not np.allclose(w[0], w[1])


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
    a, b, c, d = (_pairs(bank, g, 200) for _ in range(4))
    cfg = FitConfig.drex(reward_max_epochs=1)

    def nets(sets):
        res = _train(bank, np.random.default_rng(1), cfg, train=sets)
        return [torch.cat([p.detach().ravel() for p in n.parameters()]) for n in res.reward.nets]

    abc, abd = nets([a, b, c]), nets([a, b, d])
    # net k depends on set k alone: change the third set, and only the third net changes
    assert torch.equal(abc[0], abd[0]) and torch.equal(abc[1], abd[1])
    assert not torch.equal(abc[2], abd[2])
    with pytest.raises(ValueError, match=r"one Pairs or 3 \(one per net\) of equal size. "
                                         r"Received sizes \[200, 200\]"):
        train_reward(bank, [a, b], a, cfg)
    with pytest.raises(ValueError, match=r"Received sizes \[200, 200, 20\]"):
        train_reward(bank, (a, b, c.subset(np.arange(20))), a, cfg)


def test_the_weight_decay_of_each_preset(monkeypatch):
    """improved: decay 0.1 on every parameter; drex: D-REX's L2 term, 0.02 on the
    weight matrices only."""
    seen = []
    real = torch.optim.Adam

    def adam(params, **kw):
        opt = real(params, **kw)
        seen.append([(len(grp["params"]), grp["weight_decay"], grp["lr"])
                     for grp in opt.param_groups])  # fmt: skip
        return opt

    monkeypatch.setattr(torch.optim, "Adam", adam)
    bank, g = _bank()
    _train(bank, g, FitConfig(reward_max_epochs=1))
    _train(bank, g, FitConfig.drex(reward_max_epochs=1))
    assert seen[0] == [(2, 0.1, 1e-2)]  # one weight, one bias, one group
    assert seen[1] == [(9, 0.02, 1e-4), (9, 0.0, 1e-4)]  # 3 nets x 3 layers
