"""Stage 1 of D-REX: behaviour cloning of the demonstrator.

A deterministic MLP policy (``Method.bc_hidden``): mean-squared error on actions for
Box action spaces (outputs squashed into the action bounds, each dimension rescaled to
[-1, 1] so every one counts the same), cross-entropy for Discrete. A held-out share
of the transitions (``Method.bc_val_fraction``) drives early stopping and the best
validation epoch is kept: D-REX only needs a policy that acts like the demonstrator
when no noise is added, and a clone that overfits a few demos ranks its own noise
worse. Observations are standardised with the demos' statistics, a dimension that
never moves in them getting scale 1 (see :func:`input_stats`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from gym_drex.fit.config import FitConfig

__all__ = ["BCPolicy", "BCResult", "train_bc", "mlp", "input_stats"]


def input_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and scale for standardising the rows of ``x``.

    The scale is the std plus 1e-6, except where a dimension does not move in ``x``
    (std at most 1e-6), which gets scale 1: dividing by 1e-6 would turn any later
    change of it (a contact force that was 0 in every rollout, say) into a jump of a
    million standard deviations that nothing in training ever constrained.

    Example:
        >>> mean, scale = input_stats(np.array([[0.0, 5.0], [2.0, 5.0]], np.float32))
        >>> mean.tolist(), scale.round(4).tolist()
        ([1.0, 5.0], [1.0, 1.0])
        >>> scale.dtype
        dtype('float32')
    """
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    std = x.std(0)
    return x.mean(0), np.where(std > 1e-6, std + 1e-6, 1).astype(x.dtype)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """A ReLU MLP ``in_dim -> hidden... -> out_dim`` with a linear last layer.

    Example:
        >>> mlp(3, (8, 8), 2)(torch.zeros(5, 3)).shape
        torch.Size([5, 2])
    """
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class BCPolicy(nn.Module):
    """Deterministic policy cloned from demonstrations.

    Observations are standardised with the demos' statistics. For a bounded Box
    action space the output is ``tanh`` squashed into ``[low, high]``; for Discrete
    it is the arg-max of the logits.

    Example:
        >>> from gymnasium.spaces import Box
        >>> pi = BCPolicy(Box(-1, 1, (3,)), Box(-2, 2, (2,)), np.zeros(3), np.ones(3), (8,))
        >>> pi.act(np.zeros((4, 3), np.float32)).shape
        (4, 2)
    """

    def __init__(
        self,
        obs_space: spaces.Space,
        act_space: spaces.Space,
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        hidden: tuple[int, ...],
    ) -> None:
        super().__init__()
        self.act_space = act_space
        self.discrete = isinstance(act_space, spaces.Discrete)
        obs_dim = int(np.prod(obs_mean.shape))
        if self.discrete:
            out = int(act_space.n)
        elif isinstance(act_space, spaces.Box):
            out = int(np.prod(act_space.shape))
        else:
            raise TypeError(
                f"`act_space` should be a Box or Discrete space for behaviour cloning. "
                f"Received {act_space}"
            )
        self.net = mlp(obs_dim, tuple(hidden), out)
        self.register_buffer("obs_mean", torch.as_tensor(obs_mean, dtype=torch.float32))
        self.register_buffer("obs_std", torch.as_tensor(obs_std, dtype=torch.float32))
        if not self.discrete:
            low, high = act_space.low.reshape(-1), act_space.high.reshape(-1)
            bounded = bool(np.all(np.isfinite(low)) and np.all(np.isfinite(high)))
            self.bounded = bounded
            self.register_buffer("act_low", torch.as_tensor(low, dtype=torch.float32))
            self.register_buffer("act_high", torch.as_tensor(high, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions (Box) or logits (Discrete) for a batch of flat observations.

        Example:
            >>> from gymnasium.spaces import Box, Discrete
            >>> pi = BCPolicy(Box(-1, 1, (3,)), Discrete(4), np.zeros(3), np.ones(3), (8,))
            >>> pi(torch.zeros(5, 3)).shape
            torch.Size([5, 4])
        """
        z = self.net((obs - self.obs_mean) / self.obs_std)
        if self.discrete or not self.bounded:
            return z
        return self.act_low + (torch.tanh(z) + 1) * 0.5 * (self.act_high - self.act_low)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions for a numpy batch ``(N, obs_dim)``.

        Example:
            >>> from gymnasium.spaces import Box, Discrete
            >>> pi = BCPolicy(Box(-1, 1, (3,)), Discrete(4, start=1), np.zeros(3), np.ones(3),
            ...               (8,))
            >>> bool(np.all(pi.act(np.zeros((6, 3), np.float32)) >= 1))
            True
        """
        out = self(torch.as_tensor(obs, dtype=torch.float32))
        if self.discrete:
            return out.argmax(-1).numpy() + int(self.act_space.start)
        shape = self.act_space.shape
        return out.numpy().astype(self.act_space.dtype).reshape(len(obs), *shape)


@dataclass(frozen=True)
class BCResult:
    """A trained :class:`BCPolicy` with its losses (what :func:`train_bc` returns).

    Example:
        >>> from gymnasium.spaces import Box
        >>> x = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
        >>> r = train_bc(x, np.tanh(x[:, :1]), Box(-9, 9, (3,)), Box(-1, 1, (1,)),
        ...              FitConfig(bc_max_epochs=2))
        >>> r.epochs <= 2 and r.val_loss >= 0
        True
    """

    policy: BCPolicy
    train_loss: float
    val_loss: float
    epochs: int


def train_bc(
    obs: np.ndarray,
    acts: np.ndarray,
    obs_space: spaces.Space,
    act_space: spaces.Space,
    config: FitConfig,
    *,
    progress: Callable[[int, float], None] | None = None,
) -> BCResult:
    """Clone ``(obs, acts)`` pairs into a deterministic policy, with early stopping.

    The method's constants (``config.method.bc_*``) set the net and the training,
    ``config.bc_max_epochs`` the most epochs, ``config.seed`` the split and the
    shuffling (torch, which initialises the net, is seeded by the caller).

    Args:
        obs: ``(N, obs_dim)`` flat observations s_t.
        acts: ``(N, *act_shape)`` actions a_t taken in them.
        progress: optional callable ``(epoch, val_loss)`` for a progress bar.

    Example:
        >>> from gymnasium.spaces import Box
        >>> _ = torch.manual_seed(0)
        >>> x = np.random.default_rng(0).normal(size=(200, 3)).astype(np.float32)
        >>> y = np.tanh(x[:, :2])
        >>> r = train_bc(x, y, Box(-9, 9, (3,)), Box(-1, 1, (2,)), FitConfig(bc_max_epochs=50))
        >>> r.val_loss < 0.05
        True
    """
    m = config.method
    rng = np.random.default_rng([config.seed, 1])
    n = len(obs)
    if n < 2:
        raise ValueError(f"behaviour cloning needs at least 2 transitions. Received {n}")
    obs = np.asarray(obs, np.float32).reshape(n, -1)
    mean, std = input_stats(obs)
    policy = BCPolicy(obs_space, act_space, mean, std, m.bc_hidden)
    discrete = policy.discrete
    if discrete:  # class indices 0..n-1, whatever the space's start
        y = np.asarray(acts).reshape(n) - int(act_space.start)
    else:
        y = np.asarray(acts, np.float32).reshape(n, -1)
    perm = rng.permutation(n)
    n_val = max(1, int(round(m.bc_val_fraction * n)))
    val_idx, tr_idx = perm[:n_val], perm[n_val:]
    x_t = torch.as_tensor(obs)
    y_t = torch.as_tensor(y, dtype=torch.long if discrete else torch.float32)
    if not discrete and policy.bounded:
        # MSE on actions rescaled to [-1, 1], so every dimension counts the same.
        scale = (policy.act_high - policy.act_low) / 2

        def loss_fn(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
            return (((pred - target) / scale) ** 2).mean()
    elif discrete:
        loss_fn = nn.functional.cross_entropy
    else:
        loss_fn = nn.functional.mse_loss

    opt = torch.optim.Adam(policy.parameters(), lr=m.bc_lr)
    best, best_state, bad, epoch, train_loss = math.inf, None, 0, 0, math.nan
    for epoch in range(1, config.bc_max_epochs + 1):
        policy.train()
        order = tr_idx[rng.permutation(len(tr_idx))]
        losses = []
        for start in range(0, len(order), m.bc_batch_size):
            b = order[start : start + m.bc_batch_size]
            loss = loss_fn(policy(x_t[b]), y_t[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        train_loss = float(np.mean(losses))
        with torch.no_grad():
            val = float(loss_fn(policy(x_t[val_idx]), y_t[val_idx]))
        if progress is not None:
            progress(epoch, val)
        if val < best - 1e-7:
            best, best_state, bad = val, copy.deepcopy(policy.state_dict()), 0
        else:
            bad += 1
            if bad >= m.bc_patience:
                break
    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.eval()
    return BCResult(policy=policy, train_loss=train_loss, val_loss=best, epochs=epoch)
