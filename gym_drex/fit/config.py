"""What a fit is made of: the method a preset fixes, and what a user chooses.

Two layers, so that each number is stated once:

* :class:`Method`: the constants of a method, one frozen table per preset:
  :data:`IMPROVED` (the source paper's recipe with our measured deviations, the default)
  and :data:`DREX` (baseline D-REX, Brown et al. 2019, as its released code runs it).
  Network sizes, learning rates, the preference loss's discount, noise tolerance and
  clip, the snippet length, early-stopping patience: a user does not tune these, and a
  stage function reads them from ``config.method``, never from a default of its own.
* :class:`FitConfig`: what a user configures: the preset, the noise type, the seed,
  the rollout horizon, the offset rule, the still-pose prior, whether the reward reads
  the action, and the budget knobs that tests and quick runs shrink (noise levels,
  rollouts, pairs, epochs). The CLI exposes the first group, not the budget.

Why these and not more: every other knob the project tried either became the
preset's value or lost and was removed (benchmarks/RESULTS.md lists what was tried).
Two constants are not knobs at all: torch runs on one thread during a fit (more
threads make runs slower on small machines and break bit-for-bit reproduction), and
all rollouts of a stage step as one batch (the batch size is part of what a seeded
fit reproduces: the cloned policy's batched matmul rounds per batch size).

This module imports no torch, so ``gym-drex fit --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "FitConfig", "Method", "IMPROVED", "DREX", "METHODS", "PRESETS", "NOISE_TYPES",
    "OFFSET_RULES", "TERMINATION_RULES", "noise_for_actions", "offset_for_env",
]  # fmt: skip

NOISE_TYPES = ("epsilon", "gaussian", "ou")
#: How the trained reward is shifted (``FitConfig.offset``; see :mod:`gym_drex.fit.offset`).
OFFSET_RULES = ("absorbing", "floor", "lifted")
#: The offset rules that read the rollouts' post-termination states.
TERMINATION_RULES = ("absorbing", "lifted")


@dataclass(frozen=True)
class Method:
    """The constants of one preset's method (see the module docstring).

    Attributes:
        name: the preset's name.
        noise: the noise type when ``FitConfig.noise`` is None (epsilon-greedy
            wherever the actions are not a Box, the only type defined there).
        offset: the offset rule when ``FitConfig.offset`` is None; None: the raw
            output, unshifted.
        bc_hidden, bc_lr, bc_batch_size, bc_patience, bc_val_fraction: behaviour
            cloning's MLP, Adam learning rate, minibatch, early-stopping patience (in
            epochs) and the fraction of demo transitions held out to stop on.
        max_noise: the highest noise level; levels run evenly from 0 to it.
        fixed_horizon: rollouts run the whole horizon (``terminate_when_unhealthy``
            off where the env has it, else padded with the last observation); False:
            a rollout ends with its episode.
        still_pose_level: the noise level the still pose ranks at (``still_pose``).
        snippet_length: the length of the two snippets a pair compares.
        noise_margin: the least noise-level difference between a pair's rollouts.
        short_rollouts: what a rollout shorter than a snippet does: ``"drop"``
            (left out) or ``"whole"`` (compared whole, as D-REX's released code does,
            which gives pairs an episode-length signal). Only variable-horizon
            rollouts are ever short, so only the drex preset reads it.
        pairs_per_net: each ensemble net trains on its own pairs (D-REX's code).
        gamma: the discount of a snippet's value (1.0: the plain sum).
        eta: preference noise, ``P = eta/2 + (1-eta) sigmoid(x)`` (0: Bradley-Terry).
        clip: the return difference ``x`` is clipped to ``[-clip, clip]`` (None: not).
        ensemble_size: reward nets averaged.
        reward_hidden: hidden layers of a reward net; ``()``: linear in the
            standardised observation, then tanh.
        normalize_input: standardise the reward net's input with the rollouts' stats.
        output: the reward net's output activation, ``"tanh"`` or ``"linear"``.
        reward_lr, reward_weight_decay, decay_biases: Adam's learning rate and weight
            decay, and whether the decay reaches the biases.
        reward_batch_size: pairs per reward-learning minibatch.
        reward_patience, reward_min_delta: epochs without a validation-loss decrease
            of at least ``reward_min_delta`` before reward learning stops.

    Example:
        >>> IMPROVED.reward_hidden, DREX.reward_hidden, DREX.ensemble_size
        ((), (256, 256), 3)
    """

    name: str
    noise: str
    offset: str | None
    bc_hidden: tuple[int, ...]
    bc_lr: float
    bc_batch_size: int
    bc_patience: int
    bc_val_fraction: float
    max_noise: float
    fixed_horizon: bool
    still_pose_level: float
    snippet_length: int
    noise_margin: float
    short_rollouts: Literal["drop", "whole"]
    pairs_per_net: bool
    gamma: float
    eta: float
    clip: float | None
    ensemble_size: int
    reward_hidden: tuple[int, ...]
    normalize_input: bool
    output: Literal["tanh", "linear"]
    reward_lr: float
    reward_weight_decay: float
    decay_biases: bool
    reward_batch_size: int
    reward_patience: int
    reward_min_delta: float


#: The improved preset (the default): the source paper's recipe, discounted (0.99),
#: noise-tolerant (eta 0.1), clipped (50) preferences on fixed-horizon rollouts, with
#: three measured deviations (docs/): one linear tanh net (weight decay 0.1) instead
#: of the paper's 2x256 MLP, which scored the demonstrator's own states above faster
#: running; Ornstein-Uhlenbeck noise, since PPO on the epsilon-greedy reward held a
#: pose; and the absorbing offset, since with +1 PPO on Hopper stood still.
IMPROVED = Method(
    name="improved", noise="ou", offset="absorbing",
    bc_hidden=(256, 256), bc_lr=1e-3, bc_batch_size=256, bc_patience=10, bc_val_fraction=0.1,
    max_noise=0.95, fixed_horizon=True, still_pose_level=0.8,
    snippet_length=50, noise_margin=0.3, short_rollouts="drop",
    pairs_per_net=False,
    gamma=0.99, eta=0.1, clip=50.0, ensemble_size=1, reward_hidden=(), normalize_input=True,
    output="tanh", reward_lr=1e-2, reward_weight_decay=0.1, decay_biases=True,
    reward_batch_size=64, reward_patience=2, reward_min_delta=1e-3,
)  # fmt: skip

#: Baseline D-REX (Brown et al., CoRL 2019), kept for comparison: epsilon-greedy noise,
#: undiscounted sums, plain Bradley-Terry, no clip, variable-horizon rollouts, an
#: ensemble of 3 linear-output 2x256 MLPs without input standardisation, and the raw
#: output. As in D-REX's released MuJoCo code, a rollout shorter than a snippet is
#: compared whole, each net trains on its own pairs, and the L2 term (0.01 x the
#: squared weights, added to the loss) is weight decay 0.02 on the weights only.
DREX = dataclasses.replace(
    IMPROVED, name="drex", noise="epsilon", offset=None, fixed_horizon=False,
    short_rollouts="whole", pairs_per_net=True, gamma=1.0, eta=0.0, clip=None,
    ensemble_size=3, reward_hidden=(256, 256), normalize_input=False, output="linear",
    reward_lr=1e-4, reward_weight_decay=0.02, decay_biases=False,
)  # fmt: skip

METHODS = {m.name: m for m in (IMPROVED, DREX)}
PRESETS = tuple(METHODS)


def noise_for_actions(noise: str, box_actions: bool) -> str:
    """The noise type a preset's default becomes: the improved preset's OU noise is
    epsilon-greedy where the actions are not a Box (the only type defined there).

    Example:
        >>> noise_for_actions("ou", box_actions=False), noise_for_actions("ou", True)
        ('epsilon', 'ou')
    """
    return "epsilon" if noise != "epsilon" and not box_actions else noise


def offset_for_env(offset: str | None, watches_termination: bool) -> str | None:
    """The offset rule a fit runs: ``"absorbing"`` and ``"lifted"`` need rollouts that
    run past the env's termination condition (fixed horizon on an env with a
    ``terminate_when_unhealthy`` option); elsewhere they are ``"floor"``.

    Example:
        >>> offset_for_env("absorbing", False), offset_for_env("lifted", True)
        ('floor', 'lifted')
    """
    return "floor" if offset in TERMINATION_RULES and not watches_termination else offset


_BUDGET = ("noise_levels", "rollouts_per_level", "eval_rollouts_per_level", "n_pairs",
           "n_val_pairs", "bc_max_epochs", "reward_max_epochs")  # fmt: skip


@dataclass(frozen=True)
class FitConfig:
    """What a user configures in :func:`gym_drex.fit`; the rest is ``method``.

    Attributes:
        preset: ``"improved"`` (the default) or ``"drex"`` (baseline D-REX); picks
            :attr:`method`.
        seed: seeds everything: behaviour cloning, rollouts, pairs, reward nets.
        noise: ``"epsilon"`` (greedy), ``"gaussian"`` (action) or ``"ou"``
            (Ornstein-Uhlenbeck); None: the preset's (improved: ou, or epsilon for
            discrete actions; drex: epsilon).
        horizon: rollout length in steps (the cap in variable-horizon rollouts).
        offset: the constant added to the trained reward (:mod:`gym_drex.fit.offset`):
            ``"absorbing"``, ``"floor"`` or ``"lifted"``; None: the preset's
            (improved: absorbing, which is floor where no rollout passes a
            termination; drex: none, the raw output).
        still_pose: also rank the env's reset pose held still (zero actions) at noise
            level 0.8: the prior that doing nothing is worse than the demonstrator.
            Helps on Hopper, hurts on HalfCheetah (docs/).
        use_action: the reward reads the action too, ``R(s', a)`` instead of ``R(s')``.
        noise_levels, rollouts_per_level, eval_rollouts_per_level, n_pairs,
            n_val_pairs, bc_max_epochs, reward_max_epochs: the budget: levels evenly
            spaced from 0, rollouts per level (the last of each gives validation
            pairs), held-out rollouts per level (the correlation report only),
            training pairs, validation pairs (early stopping and the reported accuracy),
            and the most epochs of each training.

    Example:
        >>> FitConfig().method.gamma, FitConfig(preset="drex").method.gamma
        (0.99, 1.0)
        >>> FitConfig.drex(seed=3).seed, FitConfig().noise is None
        (3, True)
        >>> FitConfig(horizon=20)
        Traceback (most recent call last):
        ...
        ValueError: `horizon` should be at least the snippet length (50). Received 20

    Raises:
        ValueError: when a field is out of range; the message names it.
    """

    preset: Literal["improved", "drex"] = "improved"
    seed: int = 0
    noise: Literal["epsilon", "gaussian", "ou"] | None = None
    horizon: int = 1000
    offset: Literal["absorbing", "floor", "lifted"] | None = None
    still_pose: bool = False
    use_action: bool = False
    noise_levels: int = 20
    rollouts_per_level: int = 5
    eval_rollouts_per_level: int = 2
    n_pairs: int = 6000
    n_val_pairs: int = 1000
    bc_max_epochs: int = 200
    reward_max_epochs: int = 20

    def __post_init__(self) -> None:
        def check(ok: bool, name: str, want: str) -> None:
            if not ok:
                raise ValueError(f"`{name}` should be {want}. Received {getattr(self, name)!r}")

        if self.preset not in PRESETS:
            close = difflib.get_close_matches(str(self.preset), PRESETS, n=1)
            hint = f". Did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"`preset` should be one of {PRESETS}. Received {self.preset!r}"
                             f"{hint}")  # fmt: skip
        for name in ("seed", "horizon", *_BUDGET):
            v = getattr(self, name)
            check(isinstance(v, int) and not isinstance(v, bool), name, "an integer")
        for name in ("still_pose", "use_action"):
            check(isinstance(getattr(self, name), bool), name, "True or False")
        check(self.noise is None or self.noise in NOISE_TYPES, "noise",
              f"one of {NOISE_TYPES} or None (the preset's)")  # fmt: skip
        check(self.offset is None or self.offset in OFFSET_RULES, "offset",
              f"one of {OFFSET_RULES} or None (the preset's)")  # fmt: skip
        check(self.seed >= 0, "seed", "a non-negative integer")
        check(self.horizon >= self.method.snippet_length, "horizon",
              f"at least the snippet length ({self.method.snippet_length})")  # fmt: skip
        check(self.noise_levels >= 2, "noise_levels", "at least 2")
        check(self.eval_rollouts_per_level >= 0, "eval_rollouts_per_level", ">= 0")
        for name in ("rollouts_per_level", "n_pairs", "n_val_pairs", "bc_max_epochs",
                     "reward_max_epochs"):  # fmt: skip
            check(getattr(self, name) >= 1, name, "a positive integer")

    @classmethod
    def improved(cls, **fields: Any) -> FitConfig:
        """``FitConfig(preset="improved", ...)``, the default (see :data:`IMPROVED`).

        Example:
            >>> FitConfig.improved() == FitConfig()
            True
        """
        return cls(preset="improved", **fields)

    @classmethod
    def drex(cls, **fields: Any) -> FitConfig:
        """``FitConfig(preset="drex", ...)``: baseline D-REX (see :data:`DREX`).

        Example:
            >>> FitConfig.drex().method.ensemble_size
            3
        """
        return cls(preset="drex", **fields)

    @property
    def method(self) -> Method:
        """The preset's constants (:data:`IMPROVED` or :data:`DREX`).

        Example:
            >>> FitConfig(preset="drex").method is DREX
            True
        """
        return METHODS[self.preset]

    @property
    def levels(self) -> list[float]:
        """The noise levels, evenly spaced from 0 to the method's ``max_noise``.

        Example:
            >>> FitConfig(noise_levels=3).levels
            [0.0, 0.475, 0.95]
        """
        n, top = self.noise_levels, self.method.max_noise
        return [round(top * i / (n - 1), 10) for i in range(n)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict of every field (what card.json records as ``fit_config``).

        Example:
            >>> FitConfig(seed=2).to_dict()["seed"]
            2
        """
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FitConfig:
        """Inverse of :meth:`to_dict`; an unknown key is an error that names it.

        Example:
            >>> FitConfig.from_dict(FitConfig.drex().to_dict()) == FitConfig.drex()
            True
            >>> FitConfig.from_dict({"gama": 0.9})
            Traceback (most recent call last):
            ...
            ValueError: unknown FitConfig field(s) ['gama']; known: ['bc_max_epochs', ...]
        """
        names = sorted(f.name for f in dataclasses.fields(cls))
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"unknown FitConfig field(s) {unknown}; known: {names}")
        return cls(**d)
