"""Stage 3 of D-REX: automatically ranked snippet pairs, and the preference loss.

:func:`rank_pairs` is the stage. D-REX's ranking needs no labels: of two rollouts
whose noise levels differ by at least ``Method.noise_margin``, the less noisy one is
taken as better. A pair compares two equal-length snippets (``Method.snippet_length``
steps) of two such rollouts, from uniform start steps, so the reward is learned from
behaviour and not from episode length. Validation pairs come only from rollouts no
training pair uses (the last rollout of each level), so early stopping and the
reported accuracy are out of sample.

Pairs are stored as indices (rollout, start) and gathered per minibatch, so memory
does not grow with ``n_pairs * snippet_length * obs_dim``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from gym_drex.fit.checks import FitWarning
from gym_drex.fit.config import FitConfig
from gym_drex.fit.rollouts import Rollout

__all__ = ["Pairs", "rank_pairs", "sample_pairs", "discounted_sum", "preference_loss",
           "SnippetBank"]  # fmt: skip

#: What a rollout shorter than a snippet does (``Method.short_rollouts``).
SHORT_ROLLOUTS = ("drop", "whole")


def _flat_actions(act_space, acts: np.ndarray) -> np.ndarray:
    if act_space is None:
        return np.asarray(acts, np.float32).reshape(len(acts), -1)
    from gym_drex.demos import flatten_batch

    return np.asarray(flatten_batch(act_space, acts), np.float32).reshape(len(acts), -1)


class SnippetBank:
    """The next-observations (and actions) of all rollouts, padded into one array.

    Example:
        >>> r = Rollout(np.arange(8, dtype=np.float32).reshape(4, 2), np.zeros((3, 1)),
        ...             np.zeros(3), 0.0, 3)
        >>> bank = SnippetBank([r])
        >>> bank.gather(np.array([0]), np.array([1]), 2)[0].tolist()
        [[[4.0, 5.0], [6.0, 7.0]]]
    """

    def __init__(self, rollouts: list[Rollout], use_action: bool = False, act_space=None) -> None:
        # Usable steps: the whole (possibly padded) horizon in fixed-horizon mode, the
        # real episode otherwise; both equal len(acts).
        self.lengths = np.array([len(r.acts) for r in rollouts], np.int64)
        self.levels = np.array([r.level for r in rollouts], np.float64)
        h = int(self.lengths.max())
        d = rollouts[0].obs.shape[1]
        self.obs = np.zeros((len(rollouts), h, d), np.float32)
        for k, r in enumerate(rollouts):
            self.obs[k, : self.lengths[k]] = r.obs[1 : self.lengths[k] + 1]  # s', not s
        self.acts = None
        if use_action:
            # Flattened as the runtime wrapper flattens them (one-hot for Discrete).
            pairs = zip(self.lengths, rollouts, strict=True)
            flat = [_flat_actions(act_space, r.acts[:n]) for n, r in pairs]
            self.acts = np.zeros((len(rollouts), h, flat[0].shape[1]), np.float32)
            for k, a in enumerate(flat):
                self.acts[k, : self.lengths[k]] = a

    def gather(
        self, rollout: np.ndarray, start: np.ndarray, length: int
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Snippets ``(B, length, obs_dim)`` (and actions) at the given positions.

        Example:
            >>> r = Rollout(np.zeros((11, 2), np.float32), np.zeros((10, 1)), np.zeros(10), 0, 10)
            >>> SnippetBank([r]).gather(np.array([0, 0]), np.array([0, 5]), 4)[0].shape
            (2, 4, 2)
        """
        # a snippet of a rollout shorter than `length` runs into padding (see `mask`)
        t = np.minimum(start[:, None] + np.arange(length)[None, :], self.obs.shape[1] - 1)
        obs = self.obs[rollout[:, None], t]
        acts = None if self.acts is None else self.acts[rollout[:, None], t]
        return obs, acts

    def mask(self, rollout: np.ndarray, start: np.ndarray, length: int) -> np.ndarray:
        """``(B, length)``: which steps of each snippet the rollout has (all of them,
        unless it is shorter than ``length``; see ``short`` in :func:`sample_pairs`).

        Example:
            >>> r = Rollout(np.zeros((4, 2), np.float32), np.zeros((3, 1)), np.zeros(3), 0, 3)
            >>> SnippetBank([r]).mask(np.array([0]), np.array([0]), 5).tolist()
            [[True, True, True, False, False]]
        """
        t = start[:, None] + np.arange(length)[None, :]
        return t < self.lengths[rollout][:, None]


@dataclass(frozen=True)
class Pairs:
    """Snippet pairs as indices into a :class:`SnippetBank`; ``i`` is preferred.

    Example:
        >>> p = Pairs(np.array([0, 1]), np.array([0, 3]), np.array([2, 2]), np.array([5, 1]))
        >>> len(p), p.subset(np.array([1])).si.tolist()
        (2, [3])

    Attributes:
        ri, si: rollout and start step of the preferred (less noisy) snippet.
        rj, sj: rollout and start step of the other snippet.
    """

    ri: np.ndarray
    si: np.ndarray
    rj: np.ndarray
    sj: np.ndarray

    def __len__(self) -> int:
        return len(self.ri)

    def subset(self, idx: np.ndarray) -> Pairs:
        """The pairs at ``idx``.

        Example:
            >>> p = Pairs(np.array([0, 1]), np.array([0, 3]), np.array([2, 2]), np.array([5, 1]))
            >>> p.subset(np.array([1])).sj.tolist()
            [1]
        """
        return Pairs(self.ri[idx], self.si[idx], self.rj[idx], self.sj[idx])

    @classmethod
    def concat(cls, sets: list[Pairs]) -> Pairs:
        """One set holding every set's pairs, in order.

        Example:
            >>> p = Pairs(np.array([0]), np.array([3]), np.array([2]), np.array([1]))
            >>> len(Pairs.concat([p, p]))
            2
        """
        if not sets:
            raise ValueError("`sets` should hold at least one Pairs. Received none")
        keys = ("ri", "si", "rj", "sj")
        return cls(*(np.concatenate([getattr(p, k) for p in sets]) for k in keys))


def sample_pairs(
    levels: np.ndarray,
    lengths: np.ndarray,
    *,
    n_pairs: int,
    snippet_length: int,
    margin: float,
    rng: np.random.Generator,
    short: str,
) -> Pairs:
    """Draw ``n_pairs`` equal-length snippet pairs from rollouts whose levels differ by
    at least ``margin``; the lower-noise snippet is labelled preferred (index ``i``).

    Start positions are uniform over each rollout's usable length. Rollouts shorter
    than ``snippet_length`` are not used (``short="drop"``), or enter whole from step 0
    (``short="whole"``, as D-REX's released code does; :meth:`SnippetBank.mask` marks
    the steps they lack). A length of 0 marks a rollout as unusable either way.

    Example:
        >>> p = sample_pairs(np.array([0.0, 0.5, 0.9]), np.array([100, 100, 100]),
        ...                  n_pairs=4, snippet_length=10, margin=0.3,
        ...                  rng=np.random.default_rng(0), short="drop")
        >>> len(p), bool(np.all(np.array([0.0, 0.5, 0.9])[p.ri] < np.array([0.0, 0.5, 0.9])[p.rj]))
        (4, True)

    Raises:
        ValueError: when no two usable rollouts are ``margin`` apart.
    """
    if short not in SHORT_ROLLOUTS:
        raise ValueError(
            f"`short` should be {' or '.join(map(repr, SHORT_ROLLOUTS))}. Received {short!r}"
        )
    levels = np.asarray(levels, np.float64)
    lengths = np.asarray(lengths)
    usable = np.flatnonzero(lengths >= (snippet_length if short == "drop" else 1))
    a, b = np.meshgrid(usable, usable, indexing="ij")
    diff = levels[b] - levels[a]
    ok = (diff > 0) & (diff >= margin - 1e-9)  # a strictly less noisy than b
    cand_i, cand_j = a[ok], b[ok]
    if len(cand_i) == 0:
        need = (f"at least `snippet_length`={snippet_length} steps" if short == "drop"
                else "at least 1 step")  # fmt: skip
        raise ValueError(
            f"no rollout pair has noise levels at least `noise_margin`={margin} apart among "
            f"{len(usable)} rollouts of {need} (lengths {sorted(set(lengths.tolist()))[:10]})"
        )
    pick = rng.integers(0, len(cand_i), size=n_pairs)
    ri, rj = cand_i[pick], cand_j[pick]
    # a short rollout (short="whole") starts at 0; for the others this is the same draw
    si = rng.integers(0, np.maximum(lengths[ri] - snippet_length + 1, 1))
    sj = rng.integers(0, np.maximum(lengths[rj] - snippet_length + 1, 1))
    return Pairs(ri, si, rj, sj)


def rank_pairs(bank: SnippetBank, config: FitConfig) -> tuple[Pairs | list[Pairs], Pairs]:
    """Stage 3: ``config.n_pairs`` training and ``config.n_val_pairs`` validation pairs
    of the bank's rollouts, the less noisy snippet preferred, drawn with
    ``config.seed``. With the method's ``pairs_per_net`` and an ensemble, the training
    pairs are a list of one set per net (net 0's is the shared draw).

    The bank's rows are ``rollouts_per_level`` rollouts per level (the still pose's
    last); the last of each group of that size gives validation pairs only.

    Example:
        >>> rs = [Rollout(np.zeros((61, 2), np.float32), np.zeros((60, 1)), np.zeros(60),
        ...               lv, 60) for lv in (0.0, 0.0, 0.95, 0.95)]
        >>> cfg = FitConfig(noise_levels=2, rollouts_per_level=2, horizon=60, n_pairs=8,
        ...                 n_val_pairs=4)
        >>> train, val = rank_pairs(SnippetBank(rs), cfg)
        >>> rows = lambda p: sorted({*p.ri.tolist(), *p.rj.tolist()})
        >>> rows(train), rows(val)
        ([0, 2], [1, 3])
    """
    m = config.method
    rng = np.random.default_rng([config.seed, 2])
    kw = dict(snippet_length=m.snippet_length, margin=m.noise_margin, rng=rng,
              short=m.short_rollouts)  # fmt: skip
    is_val = _validation_rollouts(len(bank.lengths), config.rollouts_per_level)
    lengths_tr = np.where(is_val, 0, bank.lengths)
    lengths_va = np.where(is_val, bank.lengths, 0)
    train = sample_pairs(bank.levels, lengths_tr, n_pairs=config.n_pairs, **kw)
    val = sample_pairs(bank.levels, lengths_va, n_pairs=config.n_val_pairs, **kw)
    if m.pairs_per_net and m.ensemble_size > 1:  # net 0 keeps the shared set
        return [train] + [sample_pairs(bank.levels, lengths_tr, n_pairs=config.n_pairs, **kw)
                          for _ in range(m.ensemble_size - 1)], val  # fmt: skip
    return train, val


def _validation_rollouts(n: int, per_level: int) -> np.ndarray:
    """Mask of the rollouts kept for validation pairs: the last of each level.

    With a single rollout per level there is nothing to hold out, and validation
    pairs share rollouts with training pairs (a warning says so).
    """
    mask = np.zeros(n, bool)
    if per_level >= 2:
        mask[per_level - 1 :: per_level] = True
    else:
        warnings.warn(
            "`rollouts_per_level` is 1, so validation pairs share rollouts with training "
            "pairs; use 2 or more for out-of-sample validation",
            FitWarning,
            stacklevel=3,
        )
    return mask


def discounted_sum(rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    """``sum_t gamma^t r_t`` over the last axis.

    Example:
        >>> discounted_sum(torch.tensor([[1.0, 1.0, 1.0]]), 0.5)
        tensor([1.7500])
    """
    if gamma == 1.0:
        return rewards.sum(-1)
    t = torch.arange(rewards.shape[-1], dtype=rewards.dtype, device=rewards.device)
    return (rewards * gamma**t).sum(-1)


def preference_loss(
    value_i: torch.Tensor, value_j: torch.Tensor, *, eta: float, clip: float | None
) -> torch.Tensor:
    """Noise-tolerant, clipped Bradley-Terry loss for pairs where ``i`` is preferred.

    .. math::

        x = \\mathrm{clip}(V_i - V_j, -th, th), \\quad
        P(i \\succ j) = \\eta / 2 + (1 - \\eta)\\,\\sigma(x), \\quad
        L = -\\mathrm{mean}\\, \\log P(i \\succ j)

    where ``V`` is a snippet's (discounted) predicted return. With ``eta = 0`` and no
    clip this is T-REX's loss, ``-mean log sigmoid(V_i - V_j)``. The mixture is the one
    of Christiano et al. (2017); the source paper's printed Eq. 2 has ``eta * 0.5``
    outside the log, a typesetting slip. Clipping stops the gradient of pairs already
    ranked by more than ``th``, which is the point: no single pair dominates. The clip
    is symmetric, so a pair mis-ranked by more than ``th`` gets no gradient either;
    with ``eta > 0`` the loss is nearly flat out there anyway (it tends to
    ``-log(eta / 2)``).

    Computed in log space (``logaddexp``), so it is finite for any input.

    Args:
        value_i, value_j: ``(B,)`` predicted values of the preferred and other snippet.
        eta: probability that a label is a coin flip, in [0, 1) (so a label is
            wrong with probability ``eta / 2``).
        clip: threshold ``th``; None for no clipping.

    Example:
        >>> vi, vj = torch.tensor([2.0]), torch.tensor([0.0])
        >>> round(preference_loss(vi, vj, eta=0.0, clip=None).item(), 6)  # -log sigmoid(2)
        0.126928
        >>> # -log(0.05 + 0.9 sigmoid(2)):
        >>> round(preference_loss(vi, vj, eta=0.1, clip=None).item(), 6)
        0.171124

    Raises:
        ValueError: if ``eta`` is outside [0, 1) or ``clip`` is not positive.
    """
    if not 0 <= eta < 1:
        raise ValueError(f"`eta` should be in [0, 1). Received {eta}")
    if clip is not None and not clip > 0:
        raise ValueError(f"`clip` should be positive or None. Received {clip}")
    x = value_i - value_j
    if clip is not None:
        x = torch.clamp(x, -clip, clip)
    log_p = torch.nn.functional.logsigmoid(x)
    if eta > 0:
        log_p = torch.logaddexp(
            torch.full_like(log_p, math.log(eta / 2)), math.log(1 - eta) + log_p
        )
    return -log_p.mean()
