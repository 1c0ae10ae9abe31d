"""FitConfig: every knob of the D-REX pipeline, with the two presets.

The dataclass is the single source of truth: the CLI builds one ``--option`` per field
from the field's ``help`` metadata. This module imports no torch, so ``gym-drex fit
--help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "FitConfig", "NOISE_TYPES", "PRESETS", "DEFAULT_NOISE", "OFFSET_RULES", "TERMINATION_RULES",
    "LEGACY_KNOBS",
    "FIT_SEED_STRIDE",
    "noise_for_actions", "offset_for_env", "with_legacy_knobs",
]  # fmt: skip

NOISE_TYPES = ("epsilon", "gaussian", "ou")
PRESETS = ("improved", "drex")
#: The improved preset's noise type (epsilon-greedy where the actions are discrete).
DEFAULT_NOISE = "ou"


def noise_for_actions(noise: str, box_actions: bool) -> str:
    """The noise type a fit runs: the improved preset's OU noise becomes epsilon-greedy
    where the actions are not a Box (the only type defined there); others are kept.

    Example:
        >>> noise_for_actions("ou", box_actions=False), noise_for_actions("ou", True)
        ('epsilon', 'ou')
    """
    return "epsilon" if noise == DEFAULT_NOISE and not box_actions else noise


#: How the trained reward is shifted (``FitConfig.offset``).
OFFSET_RULES = ("floor", "absorbing", "lifted")
#: What a rollout shorter than a snippet does (``FitConfig.short_rollouts``).
SHORT_ROLLOUTS = ("drop", "whole")
#: The offset rules that read the rollouts' post-termination states.
TERMINATION_RULES = ("absorbing", "lifted")
#: Knobs added after results were recorded, with the value that reproduces what ran
#: before they existed: a recorded config without the knob is compared as if it had it.
#: The last three matter since the ``drex`` preset turned them on: a baseline fit
#: recorded before they existed ran with them off.
LEGACY_KNOBS: dict[str, Any] = {
    "offset": "floor", "short_rollouts": "drop", "pairs_per_net": False, "decay_biases": True,
}


def with_legacy_knobs(recorded: dict[str, Any]) -> dict[str, Any]:
    """A recorded FitConfig dict with the :data:`LEGACY_KNOBS` it lacks filled in at
    their old values, so it describes what ran.

    Example:
        >>> with_legacy_knobs({"seed": 0, "offset": "absorbing"})["offset"]
        'absorbing'
        >>> with_legacy_knobs({"seed": 0})["short_rollouts"]
        'drop'
    """
    return {**LEGACY_KNOBS, **recorded}


def offset_for_env(offset: str, watches_termination: bool) -> str:
    """The offset rule a fit runs: ``"absorbing"`` and ``"lifted"`` need rollouts that
    run past the env's termination condition (fixed horizon on an env with a
    ``terminate_when_unhealthy`` option); elsewhere they are ``"floor"``.

    Example:
        >>> offset_for_env("absorbing", False), offset_for_env("lifted", True)
        ('floor', 'lifted')
    """
    return "floor" if offset in TERMINATION_RULES and not watches_termination else offset


#: Seed step between the fits of ``FitConfig.n_fits``: grid seeds below it never share a fit.
FIT_SEED_STRIDE = 1000


def _f(default: Any, help: str, **kw: Any) -> Any:
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class FitConfig:
    """Configuration of :func:`gym_drex.fit`. The defaults are the improved preset.

    Use :meth:`improved` (the default) or :meth:`drex` (baseline D-REX, Brown et al.
    2019) and override single knobs with :func:`dataclasses.replace` or keyword
    arguments to the preset.

    Example:
        >>> FitConfig.drex().gamma, FitConfig.improved().gamma
        (1.0, 0.99)
        >>> FitConfig.improved(noise="gaussian", seed=3).noise
        'gaussian'
        >>> FitConfig(eta=1.5)
        Traceback (most recent call last):
        ...
        ValueError: `eta` should be in [0, 1). Received 1.5

    Raises:
        ValueError: when a knob is out of range; the message names it.
    """

    seed: int = _f(0, "Seed for everything: BC, rollouts, pair sampling, reward net.")
    # -- 1. behaviour cloning
    bc_hidden: tuple[int, ...] = _f((256, 256), "Hidden layer sizes of the BC policy MLP.")
    bc_lr: float = _f(1e-3, "Adam learning rate of behaviour cloning.")
    bc_batch_size: int = _f(256, "Minibatch size of behaviour cloning.")
    bc_max_epochs: int = _f(200, "Maximum BC epochs (early stopping usually ends sooner).")
    bc_patience: int = _f(10, "BC epochs without validation improvement before stopping.")
    bc_val_fraction: float = _f(0.1, "Fraction of demo transitions held out for BC early stopping.")
    # -- 2. noise injection and rollouts
    noise: Literal["epsilon", "gaussian", "ou"] = _f(
        DEFAULT_NOISE,
        "Noise type: epsilon (greedy), gaussian (action) or ou (Ornstein-Uhlenbeck). "
        "improved: ou, or epsilon for discrete actions (README, deviations); baseline: "
        "epsilon, as in D-REX.",
    )
    noise_levels: int = _f(20, "Number of noise levels, evenly spaced in [0, max_noise].")
    max_noise: float = _f(0.95, "Highest noise level (levels run from 0 to this, just under 1).")
    rollouts_per_level: int = _f(
        5, "Rollouts per noise level (the last of each level gives the validation pairs)."
    )
    eval_rollouts_per_level: int = _f(2, "Held-out rollouts per level, for the correlation report.")
    horizon: int = _f(1000, "Rollout length in steps (the cap in variable-horizon mode).")
    fixed_horizon: bool = _f(
        True,
        "Fixed-horizon rollouts: terminate_when_unhealthy=False where the env has it, else pad "
        "with an absorbing last observation. False: episodes end on termination (baseline).",
    )
    # -- 3. automatic ranking
    snippet_length: int = _f(50, "Length of the equal-length snippets compared in a pair.")
    n_pairs: int = _f(6000, "Training pairs of snippets.")
    n_val_pairs: int = _f(1000, "Held-out pairs for accuracy and early stopping.")
    noise_margin: float = _f(
        0.3, "Least noise-level difference between the two rollouts of a pair."
    )
    short_rollouts: Literal["drop", "whole"] = _f(
        "drop",
        "Rollouts shorter than snippet_length (falls within it, in variable-horizon mode): "
        "drop leaves them out of the pairs; whole compares them whole, their sum over the "
        "steps they have against a full snippet's, as D-REX's released code does (the "
        "baseline preset). whole gives the pairs the episode-length signal that fixed "
        "horizons remove.",
    )
    pairs_per_net: bool = _f(
        False,
        "With ensemble_size > 1, each net trains on its own n_pairs pairs, drawn in turn "
        "(D-REX's released code draws a set per net; the baseline preset); False: all nets "
        "see the same pairs. Validation pairs are shared either way.",
    )
    still_pose_level: float | None = _f(
        None,
        "Also rank the env's reset pose held still (zero actions) as rollouts_per_level "
        "rollouts at this noise level: below every rollout at least noise_margin less noisy, "
        "above every one that much noisier. The prior that doing nothing is worse than the "
        "demonstrator's play, as D-REX's is that noise is (None: off; an experiment, see "
        "benchmarks/RESULTS.md).",
    )
    # -- 4. reward learning
    gamma: float = _f(0.99, "Discount of the snippet value (1.0: undiscounted sum, baseline).")
    eta: float = _f(0.1, "Preference noise: P = eta/2 + (1-eta) sigmoid(x) (0: Bradley-Terry).")
    clip: float | None = _f(50.0, "Clip of the return difference x to [-clip, clip] (None: none).")
    ensemble_size: int = _f(1, "Number of reward nets averaged (baseline D-REX: 3).")
    n_fits: int = _f(
        1,
        "Independent fits whose rewards are averaged. Fit k runs the whole pipeline (BC, "
        "rollouts, pairs, reward net, offset) at seed + 1000 k, so fit 0 is the single fit "
        "of `seed`; the exported reward is their mean. Each fit's ensemble_size nets see "
        "the same pairs; these see other demonstrator clones and rollouts. Costs n_fits "
        "times the time. An experiment: PPO did worse on 5-fit averages than on single "
        "fits, on both HalfCheetah and Hopper (benchmarks/RESULTS.md, \"Averaging fits\").",
    )
    fit_tries: int = _f(
        1,
        "Fits tried, of which one is exported: try k is the whole single fit at seed + "
        "1000 k (try 0 is `seed`'s), and the one whose reward pays least for holding the "
        "env's reset pose, against the demos (report.json idle ratio, the lowest), is kept. "
        "The ratio reads no true reward. Needs n_fits = 1; costs fit_tries times the fit. "
        "An experiment (benchmarks/RESULTS.md, \"Hopper: trying fits\"): PPO stood on every "
        "Hopper fit whose ratio was 0.867 or more.",
    )
    reward_hidden: tuple[int, ...] = _f(
        (),
        "Hidden layer sizes of the reward net; empty (\"\"): linear in the standardised "
        "observation (improved: it extrapolates past the demonstrator, see README); "
        "256,256: the baseline's MLP.",
    )
    normalize_input: bool = _f(True, "Standardise observations inside the reward net.")
    output: Literal["tanh", "linear"] = _f("tanh", "Output activation of the reward net.")
    nonnegative: bool = _f(
        True,
        "Shift the trained reward by a constant (offset says which). Preferences ignore "
        "constants; PPO in envs that terminate does not: the constant sets what a step of "
        "survival is worth against ending the episode.",
    )
    offset: Literal["floor", "absorbing", "lifted"] = _f(
        "absorbing",
        "The constant added with nonnegative. floor: the reward is >= 0 (tanh + 1; a linear "
        "net minus its smallest value on the rollouts). absorbing "
        "(improved): where the fixed-horizon rollouts ran past the env's termination "
        "(terminate_when_unhealthy=False), the states after it score 0 on average, so "
        "ending an episode is worth what the rollouts' fallen states were; floor where no "
        "rollout passed one, or where the noisier half of the rollouts would then score "
        "below 0 before terminating (ending would pay; warned). lifted: the absorbing "
        "constant, raised where that guard fires just until the noisier half scores 0.05 "
        "std above 0, then lifted until the reset pose held and the zero-action rollout "
        "score that margin too, never above the floor (a candidate for the preset; "
        "benchmarks/RESULTS.md). Preferences cannot see the constant; a terminating "
        "env's PPO can (README).",
    )
    use_action: bool = _f(False, "Reward depends on the action too: R(s', a) instead of R(s').")
    reward_lr: float = _f(1e-2, "Adam learning rate of the reward net (baseline: 1e-4).")
    reward_weight_decay: float = _f(
        0.1,
        "Adam weight decay (L2) of the reward net (baseline: 0.02, on the weights only). "
        "0.1 keeps the linear net's tanh out of saturation, so better play still scores "
        "higher (README).",
    )
    decay_biases: bool = _f(
        True,
        "Apply reward_weight_decay to the biases too. D-REX's L2 term (0.01 x the squared "
        "weights, added to the loss) is reward_weight_decay=0.02 with decay_biases=False "
        "(the baseline preset).",
    )
    reward_batch_size: int = _f(64, "Pairs per reward-learning minibatch.")
    reward_max_epochs: int = _f(20, "Maximum reward-learning epochs over the training pairs.")
    reward_patience: int = _f(2, "Epochs without validation-loss improvement before stopping.")
    reward_min_delta: float = _f(
        1e-3, "Validation-loss decrease that counts as an improvement (early stopping)."
    )
    # -- misc
    n_envs: int = _f(
        0,
        "Envs stepped together in a rollout batch (0: all rollouts at once). Part of what "
        "a fit reproduces: the cloned policy runs on the batch, and another batch size can "
        "round its actions differently.",
    )
    torch_threads: int = _f(1, "torch threads during the fit (1 keeps runs reproducible).")

    def __post_init__(self) -> None:
        def check(ok: bool, name: str, want: str) -> None:
            if not ok:
                raise ValueError(f"`{name}` should be {want}. Received {getattr(self, name)!r}")

        int_fields = (
            "seed", "noise_levels", "rollouts_per_level", "eval_rollouts_per_level", "horizon",
            "snippet_length", "n_pairs", "n_val_pairs", "ensemble_size", "n_fits", "fit_tries",
            "reward_batch_size", "reward_max_epochs", "reward_patience", "bc_batch_size",
            "bc_max_epochs", "bc_patience", "n_envs", "torch_threads",
        )  # fmt: skip
        for name in int_fields:
            v = getattr(self, name)
            check(isinstance(v, int) and not isinstance(v, bool), name, "an integer")
        for name in ("fixed_horizon", "normalize_input", "nonnegative", "use_action",
                     "pairs_per_net", "decay_biases"):
            check(isinstance(getattr(self, name), bool), name, "True or False")
        float_fields = (
            "bc_lr", "bc_val_fraction", "max_noise", "noise_margin", "gamma", "eta",
            "reward_lr", "reward_weight_decay", "reward_min_delta",
        )  # fmt: skip
        for name in float_fields + ("clip", "still_pose_level"):
            v = getattr(self, name)
            if v is None and name in ("clip", "still_pose_level"):
                continue
            check(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                  name, "a finite number")  # fmt: skip
        check(self.bc_lr > 0, "bc_lr", "positive")
        check(self.reward_lr > 0, "reward_lr", "positive")
        check(self.reward_weight_decay >= 0, "reward_weight_decay", ">= 0")
        check(self.seed >= 0, "seed", "a non-negative integer")
        check(self.bc_patience >= 1, "bc_patience", "at least 1")
        check(self.reward_patience >= 1, "reward_patience", "at least 1")
        check(self.reward_min_delta >= 0, "reward_min_delta", ">= 0")
        check(self.noise in NOISE_TYPES, "noise", f"one of {NOISE_TYPES}")
        check(self.output in ("tanh", "linear"), "output", "'tanh' or 'linear'")
        check(self.offset in OFFSET_RULES, "offset", f"one of {OFFSET_RULES}")
        check(self.short_rollouts in SHORT_ROLLOUTS, "short_rollouts",
              " or ".join(map(repr, SHORT_ROLLOUTS)))
        check(0 <= self.eta < 1, "eta", "in [0, 1)")
        check(0 < self.gamma <= 1, "gamma", "in (0, 1]")
        check(self.clip is None or self.clip > 0, "clip", "positive or None")
        check(0 <= self.max_noise < 1, "max_noise", "in [0, 1)")
        check(0 < self.noise_margin < 1, "noise_margin", "in (0, 1)")
        check(0 < self.bc_val_fraction < 1, "bc_val_fraction", "in (0, 1)")
        for name in (
            "noise_levels", "rollouts_per_level", "horizon", "snippet_length", "n_pairs",
            "n_val_pairs", "ensemble_size", "n_fits", "fit_tries", "reward_batch_size",
            "reward_max_epochs", "bc_batch_size", "bc_max_epochs", "torch_threads",
        ):  # fmt: skip
            check(getattr(self, name) >= 1, name, "a positive integer")
        check(self.noise_levels >= 2, "noise_levels", "at least 2")
        check(self.eval_rollouts_per_level >= 0, "eval_rollouts_per_level", ">= 0")
        check(self.n_envs >= 0, "n_envs", ">= 0")
        check(self.snippet_length <= self.horizon, "snippet_length", f"<= horizon ({self.horizon})")
        check(
            self.noise_margin < self.max_noise,
            "noise_margin",
            f"smaller than max_noise ({self.max_noise}) so that pairs exist",
        )
        check(
            self.still_pose_level is None
            or (not isinstance(self.still_pose_level, bool)
                and self.noise_margin <= self.still_pose_level <= 1),
            "still_pose_level",
            f"None or in [noise_margin ({self.noise_margin}), 1], so that some rollouts rank "
            "above it",
        )  # fmt: skip
        check(self.fit_tries == 1 or self.n_fits == 1, "fit_tries",
              f"1 when n_fits > 1 (n_fits is {self.n_fits}): tries keep one fit, n_fits "
              "averages several")  # fmt: skip
        check(all(h >= 1 for h in self.reward_hidden), "reward_hidden", "positive sizes")
        check(all(h >= 1 for h in self.bc_hidden), "bc_hidden", "positive sizes")

    # The presets are the two columns of the README's presets table.
    @classmethod
    def improved(cls, **overrides: Any) -> FitConfig:
        """The source paper's improved recipe (the default).

        Discounted (gamma 0.99), noise-tolerant (eta 0.1), clipped (50) preferences;
        fixed-horizon rollouts; one normalised tanh reward net. Three deviations, all
        measured (README, "Deviations"): the net has no hidden layer
        (``tanh(w . standardise(s') + b) + c``, weight decay 0.1), because the paper's
        2x256 MLP scored the demonstrator's own states above faster running and above
        running backwards; the noise is Ornstein-Uhlenbeck, because PPO on the
        epsilon-greedy reward held a fixed pose instead of running; and where the
        rollouts run past a termination, ``c`` makes the states after it score 0
        (``offset="absorbing"``, unless that would make ending an episode pay), because
        with ``c = 1`` PPO on Hopper stood still.

        Example:
            >>> FitConfig.improved().ensemble_size
            1
        """
        return cls(**overrides)

    @classmethod
    def drex(cls, **overrides: Any) -> FitConfig:
        """Baseline D-REX (Brown et al., CoRL 2019), kept for comparison.

        Epsilon-greedy noise, undiscounted sums, eta 0 (plain Bradley-Terry), no clip,
        variable-horizon rollouts, an ensemble of 3 linear-output 2x256 MLPs without
        input normalisation, and the raw (unshifted) output. Three details follow D-REX's
        released MuJoCo code: a rollout shorter than a snippet is compared whole
        (``short_rollouts="whole"``), each net trains on its own pairs
        (``pairs_per_net``), and the L2 term is on the weights only, 0.01 x their squares
        added to the loss (``reward_weight_decay=0.02``, ``decay_biases=False``). The
        preset had them off before (``short_rollouts="drop"``, ``pairs_per_net=False``,
        ``reward_weight_decay=1e-4``, ``decay_biases=True``): pass those to rerun the
        earlier baseline (benchmarks/RESULTS.md, "A baseline closer to D-REX's released
        code").

        Example:
            >>> c = FitConfig.drex()
            >>> (c.noise, c.eta, c.clip, c.fixed_horizon, c.ensemble_size, c.output)
            ('epsilon', 0.0, None, False, 3, 'linear')
            >>> (c.short_rollouts, c.pairs_per_net, c.reward_weight_decay, c.decay_biases)
            ('whole', True, 0.02, False)
        """
        base = dict(
            noise="epsilon", gamma=1.0, eta=0.0, clip=None, fixed_horizon=False,
            ensemble_size=3, normalize_input=False, output="linear", nonnegative=False,
            offset="floor", short_rollouts="whole", pairs_per_net=True,
            reward_hidden=(256, 256), reward_lr=1e-4, reward_weight_decay=0.02,
            decay_biases=False,
        )  # fmt: skip
        base.update(overrides)
        return cls(**base)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> FitConfig:
        """A preset by name: ``"improved"`` or ``"drex"``.

        Example:
            >>> FitConfig.preset("drex").eta
            0.0
        """
        if name not in PRESETS:
            import difflib

            close = difflib.get_close_matches(name, PRESETS, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"`preset` should be one of {PRESETS}. Received {name!r}.{hint}")
        return getattr(cls, name)(**overrides)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict of every field (tuples become lists).

        Example:
            >>> FitConfig.drex().to_dict()["reward_hidden"]
            [256, 256]
        """
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FitConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error. A knob of
        :data:`LEGACY_KNOBS` that ``d`` lacks (a config recorded before the knob
        existed) takes its old value, so the dict still describes what ran.

        Example:
            >>> FitConfig.from_dict(FitConfig.drex().to_dict()) == FitConfig.drex()
            True
            >>> old = FitConfig.improved().to_dict(); del old["offset"]
            >>> FitConfig.from_dict(old).offset
            'floor'
        """
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"unknown FitConfig field(s) {unknown}; known: {sorted(names)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in with_legacy_knobs(d).items()}
        return cls(**kw)

    @property
    def fit_seeds(self) -> list[int]:
        """The seeds of the :attr:`n_fits` fits whose rewards are averaged: ``seed``,
        then steps of :data:`FIT_SEED_STRIDE`.

        Example:
            >>> FitConfig(seed=3, n_fits=3).fit_seeds
            [3, 1003, 2003]
        """
        return self._strided_seeds(self.n_fits)

    @property
    def try_seeds(self) -> list[int]:
        """The seeds of the :attr:`fit_tries` fits tried: ``seed``, then steps of
        :data:`FIT_SEED_STRIDE` (the seeds :attr:`fit_seeds` would average).

        Example:
            >>> FitConfig(seed=3, fit_tries=3).try_seeds
            [3, 1003, 2003]
        """
        return self._strided_seeds(self.fit_tries)

    def _strided_seeds(self, n: int) -> list[int]:
        return [self.seed + FIT_SEED_STRIDE * k for k in range(n)]

    @property
    def levels(self) -> list[float]:
        """The noise levels, evenly spaced from 0 to ``max_noise``.

        Example:
            >>> FitConfig(noise_levels=3, max_noise=0.9).levels
            [0.0, 0.45, 0.9]
        """
        n = self.noise_levels
        return [round(self.max_noise * i / (n - 1), 10) for i in range(n)]
