"""Stage 4 of D-REX: the reward net and its training on snippet pairs.

:func:`train_reward` is the stage (the offset that ends it is :mod:`gym_drex.fit.offset`).
One class, :class:`RewardNet`: an MLP ``R(s'[, a])`` with optional input
standardisation (fixed statistics of the rollout observations, never of rewards) and
a ``tanh`` or linear output. The improved preset's net has no hidden layer, so the
reward is ``tanh(w . standardise(s') + b)``: the paper's 2x256 MLP scored the
demonstrator's own states above faster running, while a linear net extrapolates past
the demonstrator (docs/). The baseline's ensemble is :class:`RewardEnsemble`, a list
of nets averaged in one place; each member has its own loss, so training the list
jointly is the same as training the members one by one on the same minibatches.
Training keeps the epoch of the lowest validation loss.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gym_drex.fit.bc import input_stats, mlp
from gym_drex.fit.config import FitConfig, Method
from gym_drex.fit.preferences import Pairs, SnippetBank, discounted_sum, preference_loss

__all__ = ["RewardNet", "RewardEnsemble", "RewardTrainResult", "train_reward"]


class RewardNet(nn.Module):
    """``R(s'[, a])``: standardise, MLP, then ``tanh`` (improved) or nothing (baseline).

    Example:
        >>> net = RewardNet(3, 0, hidden=(8,), output="tanh",
        ...                 mean=np.zeros(3), std=np.ones(3))
        >>> r = net(torch.zeros(2, 5, 3))
        >>> r.shape, bool(torch.all(r.abs() <= 1))
        (torch.Size([2, 5]), True)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int = 0,
        *,
        hidden: tuple[int, ...],
        output: str,
        mean: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        in_dim = obs_dim + act_dim
        self.obs_dim, self.act_dim, self.output = obs_dim, act_dim, output
        self.net = mlp(in_dim, tuple(hidden), 1)
        mean = np.zeros(in_dim) if mean is None else np.asarray(mean)
        std = np.ones(in_dim) if std is None else np.asarray(std)
        self.register_buffer("in_mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("in_std", torch.as_tensor(std, dtype=torch.float32))

    def forward(self, obs: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor:
        """Rewards of shape ``obs.shape[:-1]``.

        Example:
            >>> net = RewardNet(2, 1, hidden=(4,), output="tanh")
            >>> net(torch.zeros(3, 2), torch.zeros(3, 1)).shape
            torch.Size([3])
        """
        x = obs if act is None else torch.cat([obs, act], -1)
        z = self.net((x - self.in_mean) / self.in_std).squeeze(-1)
        return torch.tanh(z) if self.output == "tanh" else z


class RewardEnsemble(nn.Module):
    """The mean of one or more :class:`RewardNet` (the baseline uses three).

    Example:
        >>> e = RewardEnsemble([RewardNet(2, hidden=(4,), output="linear") for _ in range(3)])
        >>> e(torch.zeros(7, 2)).shape, e.members(torch.zeros(7, 2)).shape
        (torch.Size([7]), torch.Size([3, 7]))
    """

    def __init__(self, nets: list[RewardNet], offset: float = 0.0) -> None:
        super().__init__()
        self.nets = nn.ModuleList(nets)
        # A constant added after training (gym_drex.fit.offset); preferences
        # between equal-length snippets do not depend on it.
        self.register_buffer("offset", torch.tensor(float(offset)))

    def members(self, obs: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor:
        """Each member's rewards, stacked on a new first axis.

        Example:
            >>> e = RewardEnsemble([RewardNet(2, hidden=(), output="tanh") for _ in range(2)])
            >>> e.members(torch.zeros(5, 2)).shape
            torch.Size([2, 5])
        """
        return torch.stack([n(obs, act) for n in self.nets])

    def forward(self, obs: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor:
        """The ensemble reward: the average of the members, plus the offset.

        Example:
            >>> e = RewardEnsemble([RewardNet(2, hidden=(4,), output="tanh")], offset=1.0)
            >>> bool(torch.all(e(torch.zeros(5, 2)) >= 0))  # tanh + 1
            True
        """
        return self.members(obs, act).mean(0) + self.offset


@dataclass(frozen=True)
class RewardTrainResult:
    """The trained reward and its learning curve (what :func:`train_reward` returns).

    ``history`` holds one entry per epoch; ``reward`` is the ensemble at the epoch
    early stopping kept.

    Example:
        >>> net = RewardEnsemble([RewardNet(2, hidden=(4,), output="tanh")])
        >>> r = RewardTrainResult(net, 0.9, 0.8, 0.4, 3, [])
        >>> r.val_accuracy, r.epochs
        (0.8, 3)
    """

    reward: RewardEnsemble
    train_accuracy: float
    val_accuracy: float
    val_loss: float
    epochs: int
    history: list[dict]


def _pair_values(model: RewardEnsemble, bank: SnippetBank, pairs: Pairs, length: int,
                 gamma: float, member: int | None = None):  # fmt: skip
    """Each member's (or only ``member``'s) discounted snippet values, ``(M, B)``."""

    def t(x):
        return None if x is None else torch.as_tensor(x)

    def rewards(o, a):
        if member is None:
            return model.members(t(o), t(a))  # (M, B, L)
        return model.nets[member](t(o), t(a))[None]

    out = []
    for r, st in ((pairs.ri, pairs.si), (pairs.rj, pairs.sj)):
        o, a = bank.gather(r, st, length)
        rew = rewards(o, a)
        valid = bank.mask(r, st, length)
        if not valid.all():  # a rollout shorter than the snippet: only its own steps count
            rew = rew * torch.as_tensor(valid, dtype=rew.dtype)
        out.append(discounted_sum(rew, gamma))
    return out[0], out[1]


def _evaluate(model: RewardEnsemble, bank: SnippetBank, pairs: Pairs, m: Method,
              batch: int = 1024) -> tuple[float, float]:  # fmt: skip
    """The members' summed preference loss (mean over pairs) and the ensemble's
    accuracy on ``pairs``, in batches of ``batch`` pairs."""
    losses, correct = [], []
    with torch.no_grad():
        for s in range(0, len(pairs), batch):
            sub = pairs.subset(np.arange(s, min(s + batch, len(pairs))))
            vi, vj = _pair_values(model, bank, sub, m.snippet_length, m.gamma)
            losses.append(
                sum(preference_loss(vi[k], vj[k], eta=m.eta, clip=m.clip) for k in range(len(vi)))
                .item() * len(sub)
            )  # fmt: skip
            correct.append((vi.mean(0) > vj.mean(0)).numpy())
    return float(np.sum(losses) / len(pairs)), float(np.concatenate(correct).mean())


def train_reward(
    bank: SnippetBank,
    train_pairs: Pairs | list[Pairs],
    val_pairs: Pairs,
    config: FitConfig,
    *,
    progress: Callable[[int, dict], None] | None = None,
) -> RewardTrainResult:
    """Stage 4: fit the reward to the ranked pairs with Adam, keeping the best
    validation epoch.

    The method's constants (``config.method``) set the nets, the loss and the training;
    ``config.reward_max_epochs`` the most epochs, ``config.seed`` the shuffling (torch,
    which initialises the nets, is seeded by the caller); ``use_action`` is the bank's.
    Input statistics for normalisation come from the observations in ``bank``
    (rollouts of the cloned policy), never from rewards. ``train_pairs`` may be one
    set for every net or a list of one set per net (``Method.pairs_per_net``); the
    validation pairs and the early stop are shared.

    Example:
        >>> from gym_drex.fit.rollouts import Rollout
        >>> from gym_drex.fit.preferences import rank_pairs
        >>> g = np.random.default_rng(0); _ = torch.manual_seed(0)
        >>> rolls = [Rollout(g.normal(lv, 1, (51, 2)).astype(np.float32), np.zeros((50, 1)),
        ...                  np.zeros(50), lv, 50) for lv in (0.0, 0.0, 0.95, 0.95)]
        >>> cfg = FitConfig(noise_levels=2, rollouts_per_level=2, horizon=50, n_pairs=200,
        ...                 n_val_pairs=50, reward_max_epochs=5)
        >>> bank = SnippetBank(rolls)
        >>> res = train_reward(bank, *rank_pairs(bank, cfg), cfg)
        >>> res.val_accuracy > 0.9
        True
    """
    m = config.method
    rng = np.random.default_rng([config.seed, 3])
    model = _new_ensemble(bank, m)
    per_net = isinstance(train_pairs, (list, tuple))
    if per_net and (len(train_pairs) != m.ensemble_size
                    or len({len(p) for p in train_pairs}) != 1):  # fmt: skip
        sizes = [len(p) for p in train_pairs]
        raise ValueError(f"`train_pairs` should be one Pairs or {m.ensemble_size} (one per "
                         f"net) of equal size. Received sizes {sizes}")  # fmt: skip
    if m.decay_biases:
        opt = torch.optim.Adam(model.parameters(), lr=m.reward_lr,
                               weight_decay=m.reward_weight_decay)  # fmt: skip
    else:
        params = list(model.parameters())
        groups = [
            {"params": [p for p in params if p.dim() > 1]},
            {"params": [p for p in params if p.dim() <= 1], "weight_decay": 0.0},
        ]
        opt = torch.optim.Adam(groups, lr=m.reward_lr, weight_decay=m.reward_weight_decay)
    best, best_state, bad, history = math.inf, None, 0, []
    epoch = 0
    for epoch in range(1, config.reward_max_epochs + 1):
        model.train()
        _train_epoch(model, bank, train_pairs, m, opt, rng)
        model.eval()
        val_loss, val_acc = _evaluate(model, bank, val_pairs, m)
        row = {"epoch": epoch, "val_loss": val_loss, "val_accuracy": val_acc}
        history.append(row)
        if progress is not None:
            progress(epoch, row)
        if val_loss < best - m.reward_min_delta:
            best, best_state, bad = val_loss, copy.deepcopy(model.state_dict()), 0
        else:
            bad += 1
            if bad >= m.reward_patience:
                break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    if per_net:  # the accuracy of the ensemble on every net's training pairs
        train_pairs = Pairs.concat(train_pairs)
    _, train_acc = _evaluate(model, bank, train_pairs, m)
    val_loss, val_acc = _evaluate(model, bank, val_pairs, m)
    return RewardTrainResult(model, train_acc, val_acc, val_loss, epoch, history)


def _new_ensemble(bank: SnippetBank, m: Method) -> RewardEnsemble:
    """The method's untrained ensemble, standardising with the bank's statistics."""
    obs_dim = bank.obs.shape[-1]
    act_dim = 0 if bank.acts is None else bank.acts.shape[-1]
    mean = std = None
    if m.normalize_input:
        flat = [bank.obs[k, : bank.lengths[k]] for k in range(len(bank.lengths))]
        x = np.concatenate(flat)
        if bank.acts is not None:
            xa = np.concatenate([bank.acts[k, : bank.lengths[k]] for k in range(len(bank.lengths))])
            x = np.concatenate([x, xa], -1)
        mean, std = input_stats(x)
    return RewardEnsemble([
        RewardNet(obs_dim, act_dim, hidden=m.reward_hidden, output=m.output, mean=mean, std=std)
        for _ in range(m.ensemble_size)
    ])  # fmt: skip


def _train_epoch(
    model: RewardEnsemble, bank: SnippetBank, train_pairs: Pairs | list[Pairs], m: Method,
    opt: torch.optim.Optimizer, rng: np.random.Generator,
) -> None:  # fmt: skip
    """One epoch over the training pairs, in minibatches of ``m.reward_batch_size``."""
    per_net = isinstance(train_pairs, (list, tuple))
    if per_net:
        orders = [rng.permutation(len(p)) for p in train_pairs]
        n_train = len(orders[0])  # the sets are of equal size (checked by the caller)
    else:
        order = rng.permutation(len(train_pairs))
        n_train = len(order)
    size, length = m.reward_batch_size, m.snippet_length
    for s in range(0, n_train, size):
        # Members are independent: the sum of their losses trains each on its own.
        if per_net:
            loss = 0.0
            for k, (p, o) in enumerate(zip(train_pairs, orders, strict=True)):
                vi, vj = _pair_values(model, bank, p.subset(o[s : s + size]), length, m.gamma,
                                      member=k)  # fmt: skip
                loss = loss + preference_loss(vi[0], vj[0], eta=m.eta, clip=m.clip)
        else:
            sub = train_pairs.subset(order[s : s + size])
            vi, vj = _pair_values(model, bank, sub, length, m.gamma)
            loss = sum(preference_loss(vi[k], vj[k], eta=m.eta, clip=m.clip)
                       for k in range(len(vi)))  # fmt: skip
        opt.zero_grad()
        loss.backward()
        opt.step()
