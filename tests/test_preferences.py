import math

import numpy as np
import pytest
import torch

from gym_drex.fit.config import FitConfig
from gym_drex.fit.preferences import (
    SnippetBank,
    discounted_sum,
    preference_loss,
    rank_pairs,
    sample_pairs,
)
from gym_drex.fit.rollouts import Rollout


def sig(x):
    return 1 / (1 + math.exp(-x))


@pytest.mark.parametrize("d", [-3.0, -0.5, 0.0, 0.7, 4.0])
def test_eta_zero_is_plain_bradley_terry(d):
    vi, vj = torch.tensor([d + 1.0]), torch.tensor([1.0])
    want = -math.log(sig(d))
    assert preference_loss(vi, vj, eta=0.0, clip=None).item() == pytest.approx(want, rel=1e-6)
    # T-REX writes it as a softmax over the two returns: the same number.
    logits = torch.stack([vi, vj], 1)
    ce = torch.nn.functional.cross_entropy(logits, torch.zeros(1, dtype=torch.long))
    assert preference_loss(vi, vj, eta=0.0, clip=None).item() == pytest.approx(ce.item(), rel=1e-5)


def test_noise_tolerant_values_by_hand():
    vi, vj = torch.tensor([2.0, -1.0]), torch.tensor([0.0, 0.0])
    eta = 0.1
    p1 = eta / 2 + (1 - eta) * sig(2.0)
    p2 = eta / 2 + (1 - eta) * sig(-1.0)
    want = -(math.log(p1) + math.log(p2)) / 2
    assert preference_loss(vi, vj, eta=eta, clip=None).item() == pytest.approx(want, rel=1e-6)


def test_clip_extreme_differences():
    big = torch.tensor([1e4]), torch.tensor([0.0])
    # Clipped at 50: the loss is that of x = 50, and no gradient flows.
    want = -math.log(0.05 + 0.9 * sig(50.0))
    assert preference_loss(*big, eta=0.1, clip=50).item() == pytest.approx(want, rel=1e-6)
    vi = torch.tensor([1e4], requires_grad=True)
    preference_loss(vi, torch.tensor([0.0]), eta=0.1, clip=50).backward()
    assert vi.grad.item() == 0.0
    # A badly wrong pair: bounded by -log(eta/2) with eta, finite without.
    wrong = torch.tensor([-1e4]), torch.tensor([0.0])
    assert preference_loss(*wrong, eta=0.1, clip=50).item() == pytest.approx(
        -math.log(0.05 + 0.9 * sig(-50.0)), rel=1e-6
    )
    assert preference_loss(*wrong, eta=0.0, clip=None).item() == pytest.approx(1e4, rel=1e-6)
    assert math.isfinite(preference_loss(*wrong, eta=0.1, clip=None).item())
    assert preference_loss(*wrong, eta=0.1, clip=None).item() <= -math.log(0.05) + 1e-6


def test_loss_is_vectorised_mean():
    vi, vj = torch.randn(1000), torch.randn(1000)
    each = torch.stack(
        [preference_loss(vi[k : k + 1], vj[k : k + 1], eta=0.2, clip=None) for k in range(1000)]
    )
    got = preference_loss(vi, vj, eta=0.2, clip=None).item()
    assert got == pytest.approx(each.mean().item(), rel=1e-5)


@pytest.mark.parametrize("kw", [{"eta": 1.0}, {"eta": -0.1}, {"clip": 0.0}])
def test_loss_bad_arguments(kw):
    with pytest.raises(ValueError, match="`(eta|clip)`"):
        preference_loss(torch.zeros(1), torch.zeros(1), **{"eta": 0.0, "clip": None, **kw})


def test_discounted_sum_by_hand():
    r = torch.tensor([[1.0, 2.0, 3.0]])
    assert discounted_sum(r, 1.0).item() == 6.0
    assert discounted_sum(r, 0.9).item() == pytest.approx(1 + 0.9 * 2 + 0.81 * 3)


def test_sample_pairs_respects_margin_and_seed():
    levels = np.repeat([0.0, 0.1, 0.2, 0.5, 0.9], 3)
    lengths = np.full(len(levels), 100)
    kw = dict(n_pairs=500, snippet_length=30, margin=0.3, short="drop")
    p = sample_pairs(levels, lengths, rng=np.random.default_rng(0), **kw)
    assert np.all(levels[p.rj] - levels[p.ri] >= 0.3 - 1e-9)
    assert np.all(p.si + 30 <= 100) and np.all(p.sj + 30 <= 100)
    q = sample_pairs(levels, lengths, rng=np.random.default_rng(0), **kw)
    assert all(np.array_equal(getattr(p, f), getattr(q, f)) for f in ("ri", "si", "rj", "sj"))


def test_sample_pairs_skips_short_rollouts_and_errors():
    levels = np.array([0.0, 0.9, 0.9])
    lengths = np.array([100, 10, 100])
    p = sample_pairs(levels, lengths, n_pairs=50, snippet_length=20, margin=0.3,
                     rng=np.random.default_rng(1), short="drop")  # fmt: skip
    assert set(p.rj.tolist()) == {2}
    with pytest.raises(ValueError, match="noise_margin"):
        sample_pairs(levels, lengths, n_pairs=5, snippet_length=20, margin=0.95,
                     rng=np.random.default_rng(1), short="drop")  # fmt: skip


def test_snippet_bank_uses_next_observations():
    obs = np.arange(12, dtype=np.float32).reshape(6, 2)  # s_0 .. s_5
    r = Rollout(obs, np.zeros((5, 1)), np.zeros(5), 0.0, 5)
    bank = SnippetBank([r], use_action=True)
    snip, acts = bank.gather(np.array([0]), np.array([0]), 2)
    assert snip[0].tolist() == [[2, 3], [4, 5]]  # s_1, s_2: R(s'), not R(s)
    assert acts.shape == (1, 2, 1)


def _rollout(n, level, value=0.0):
    obs = np.full((n + 1, 2), value, np.float32)
    return Rollout(obs, np.zeros((n, 1), np.float32), np.zeros(n), level, n)


def test_short_rollouts_enter_whole_only_when_asked():
    levels, lengths = np.array([0.0, 0.0, 0.9, 0.9]), np.array([30, 30, 30, 4])
    kw = dict(n_pairs=400, snippet_length=10, margin=0.3)
    drop = sample_pairs(levels, lengths, rng=np.random.default_rng(0), short="drop", **kw)
    assert 3 not in set(drop.rj.tolist())
    whole = sample_pairs(levels, lengths, rng=np.random.default_rng(0), short="whole", **kw)
    short = whole.rj == 3
    assert short.any() and np.all(whole.sj[short] == 0)  # a short rollout starts at step 0
    assert np.all(whole.sj[~short] <= 20)  # the others as before: starts in [0, 30 - 10]
    # "drop" is the draw made before "whole" existed (recorded at 6f93910)
    old = sample_pairs(levels, lengths, rng=np.random.default_rng(0), short="drop",
                       **{**kw, "n_pairs": 6})  # fmt: skip
    assert [old.ri.tolist(), old.si.tolist(), old.rj.tolist(), old.sj.tolist()] == [
        [1, 1, 1, 0, 0, 0], [1, 0, 3, 17, 13, 19], [2, 2, 2, 2, 2, 2], [10, 12, 20, 15, 13, 11]]
    with pytest.raises(ValueError, match="`short` should be 'drop' or 'whole'"):
        sample_pairs(levels, lengths, rng=np.random.default_rng(0), short="keep", **kw)
    with pytest.raises(ValueError, match="rollouts of at least 1 step"):
        sample_pairs(levels, np.array([0, 0, 5, 5]), rng=np.random.default_rng(0),
                     short="whole", **kw)  # fmt: skip


def test_snippets_past_a_short_rollouts_end_are_masked():
    bank = SnippetBank([_rollout(4, 0.0, 1.0), _rollout(3, 0.9, 2.0)])  # every rollout < 6
    obs, _ = bank.gather(np.array([0, 1]), np.array([0, 0]), 6)
    assert obs.shape == (2, 6, 2)  # indices past the padding are clamped, not out of range
    mask = bank.mask(np.array([0, 1]), np.array([0, 0]), 6)
    assert mask.sum(1).tolist() == [4, 3]


def test_rank_pairs_holds_out_the_last_rollout_of_each_level():
    """Validation pairs come from rollouts no training pair uses; the drex preset draws
    one training set per net (net 0's is the shared draw), the improved one a single set."""
    cfg = FitConfig(noise_levels=3, rollouts_per_level=3, horizon=60, n_pairs=300,
                    n_val_pairs=100)  # fmt: skip
    bank = SnippetBank([_rollout(60, lv) for lv in np.repeat(cfg.levels, 3)])
    train, val = rank_pairs(bank, cfg)
    rows = lambda p: set(p.ri.tolist()) | set(p.rj.tolist())  # noqa: E731
    assert rows(val) == {2, 5, 8} and not rows(train) & rows(val)
    assert (len(train), len(val)) == (300, 100)
    sets, val2 = rank_pairs(bank, FitConfig.drex(**{k: getattr(cfg, k) for k in (
        "noise_levels", "rollouts_per_level", "horizon", "n_pairs", "n_val_pairs")}))
    assert len(sets) == 3 and all(len(s) == 300 for s in sets)
    assert np.array_equal(sets[0].ri, train.ri) and not np.array_equal(sets[1].ri, train.ri)
    assert np.array_equal(val2.ri, val.ri)  # the same draws before the nets' own sets
