"""Stage 2 of D-REX: noise injected into the cloned policy, one level per env.

Three noise types, each taking a level in [0, 1) per env of a batch:

* ``epsilon``: with probability ``level`` the action is replaced by a uniform random
  action (D-REX's epsilon-greedy; the only type that also works for Discrete).
* ``gaussian``: ``a + level * (high - low) / 2 * N(0, 1)``, clipped to the bounds.
* ``ou``: Ornstein-Uhlenbeck, temporally correlated. Discretised as
  ``x <- (1 - theta) x + sqrt(1 - (1 - theta)^2) * level * (high - low) / 2 * N(0, 1)``
  so its stationary standard deviation equals the Gaussian type's at the same level
  and the two differ only in correlation (about ``1 / theta`` steps, theta = 0.15).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["ActionNoise"]


class ActionNoise:
    """Batched action noise with a level per env.

    Example:
        >>> from gymnasium.spaces import Box
        >>> rng = np.random.default_rng(0)
        >>> noise = ActionNoise("gaussian", [0.0, 0.5], Box(-1, 1, (2,)), rng)
        >>> a = noise(np.zeros((2, 2), np.float32))
        >>> bool(np.all(a[0] == 0)), bool(np.all(np.abs(a[1]) <= 1))
        (True, True)

    Raises:
        ValueError: for an unknown noise type, a level outside [0, 1], or a Gaussian /
            OU noise on a non-Box action space.
    """

    theta = 0.15

    def __init__(
        self,
        kind: str,
        levels: np.ndarray | list[float],
        act_space: spaces.Space,
        rng: np.random.Generator,
    ) -> None:
        if kind not in ("epsilon", "gaussian", "ou"):
            raise ValueError(f"`kind` should be 'epsilon', 'gaussian' or 'ou'. Received {kind!r}")
        levels = np.asarray(levels, np.float64).reshape(-1)
        if np.any(levels < 0) or np.any(levels > 1):
            raise ValueError(f"`levels` should be in [0, 1]. Received {levels.tolist()}")
        if kind != "epsilon" and not isinstance(act_space, spaces.Box):
            raise ValueError(
                f"`kind` {kind!r} needs a Box action space; use 'epsilon' for "
                f"{type(act_space).__name__} actions"
            )
        self.kind, self.levels, self.space, self.rng = kind, levels, act_space, rng
        if isinstance(act_space, spaces.Box):
            self.low = act_space.low.astype(np.float64)
            self.high = act_space.high.astype(np.float64)
            if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))):
                raise ValueError(
                    f"`act_space` should have finite bounds to scale noise. Received {act_space}"
                )
            self.half = (self.high - self.low) / 2
        self._ou = None
        self.reset()

    def reset(self) -> None:
        """Restart the temporally correlated state (OU) at zero.

        Example:
            >>> from gymnasium.spaces import Box
            >>> ou = ActionNoise("ou", [0.5], Box(-1, 1, (1,)), np.random.default_rng(0))
            >>> _ = ou(np.zeros((1, 1), np.float32)); ou.reset(); float(ou._ou[0, 0])
            0.0
        """
        if self.kind == "ou":
            self._ou = np.zeros((len(self.levels), *self.space.shape))

    def _level(self, ndim: int) -> np.ndarray:
        return self.levels.reshape(-1, *([1] * (ndim - 1)))

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        """Noisy copy of a batch of greedy ``actions`` (one row per env)."""
        n = len(actions)
        if n != len(self.levels):
            raise ValueError(f"`actions` should have {len(self.levels)} rows. Received {n}")
        if self.kind == "epsilon":
            out = np.array(actions, copy=True)
            swap = self.rng.random(n) < self.levels
            if np.any(swap):
                k = int(swap.sum())
                if isinstance(self.space, spaces.Discrete):
                    out[swap] = self.space.start + self.rng.integers(0, self.space.n, size=k)
                else:
                    u = self.rng.random((k, *self.space.shape))
                    out[swap] = self.low + u * (self.high - self.low)
            return out
        a = np.asarray(actions, np.float64)
        lvl = self._level(a.ndim)
        z = self.rng.standard_normal(a.shape)
        if self.kind == "gaussian":
            noisy = a + lvl * self.half * z
        else:
            keep = 1 - self.theta
            self._ou = keep * self._ou + np.sqrt(1 - keep**2) * lvl * self.half * z
            noisy = a + self._ou
        return np.clip(noisy, self.low, self.high).astype(self.space.dtype)
