"""``gym_drex.fit``: demonstrations in, an ONNX reward model out.

:func:`fit` reads top to bottom as the four D-REX stages, each a public function of
its own module that takes the :class:`~gym_drex.fit.config.FitConfig`:

1. behaviour cloning of the demonstrator (:func:`~gym_drex.fit.bc.train_bc`);
2. noise injection: rollouts of the clone at every noise level
   (:func:`~gym_drex.fit.rollouts.noisy_rollouts`);
3. automatic ranking into snippet pairs, the less noisy preferred
   (:func:`~gym_drex.fit.preferences.rank_pairs`);
4. reward learning on the pairs (:func:`~gym_drex.fit.reward_net.train_reward`),
   then the constant offset (:func:`~gym_drex.fit.offset.apply_offset`);

then export (:mod:`~gym_drex.fit.export`) and the card and report
(:mod:`~gym_drex.fit.card`). Everything is seeded from ``config.seed`` (torch once, at
the start, on one thread; each stage its own numpy generator), so a seeded fit
rebuilds the same model.onnx bytes on the same library versions and CPU kernels.
Nothing reads the env's reward except the report. Inputs are checked before any work
(:mod:`~gym_drex.fit.checks`); the warnings raised during the stages are held and
shown after the progress bars close, and the fit's own go into report.json.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gym_drex._format import CARD_FILENAME, MODEL_FILENAME, atomic_dir
from gym_drex.demos import Demonstrations
from gym_drex.fit import card as cards
from gym_drex.fit._mujoco import mujoco_warnings_once
from gym_drex.fit.bc import train_bc
from gym_drex.fit.checks import (
    FitWarning,
    check_demos_size,
    check_out_dir,
    demos_source,
    idle_warning,
    probe_env,
)
from gym_drex.fit.config import FitConfig, noise_for_actions, offset_for_env
from gym_drex.fit.export import export_reward
from gym_drex.fit.kinds import env_kind
from gym_drex.fit.offset import apply_offset
from gym_drex.fit.preferences import Pairs, SnippetBank, rank_pairs
from gym_drex.fit.report import plot_report
from gym_drex.fit.reward_net import RewardEnsemble, train_reward
from gym_drex.fit.rollouts import env_spec, noisy_rollouts, still_pose_rollouts, watches_termination

__all__ = ["fit", "FitResult", "default_model_id"]

#: torch threads during a fit: one keeps runs reproducible, and on small machines more
#: threads make the small matmuls of a fit slower, not faster.
TORCH_THREADS = 1


@dataclass
class FitResult:
    """What :func:`fit` produced.

    Attributes:
        out_dir: the model folder, or None when nothing was written.
        report: the contents of report.json (phase times, losses, accuracies,
            correlations, true return per noise level, warnings).
        card: the contents of card.json.
        reward: the trained torch reward (an ensemble of one or more nets).
        onnx_bytes: the serialised ONNX model.

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> net = RewardEnsemble([RewardNet(3, hidden=(4,), output="tanh")])
        >>> res = FitResult(None, {}, {"id": "DREX-Pendulum-v0"}, net, b"")
        >>> res.card["id"], res.model_path
        ('DREX-Pendulum-v0', None)
    """

    out_dir: Path | None
    report: dict[str, Any]
    card: dict[str, Any]
    reward: RewardEnsemble = field(repr=False)
    onnx_bytes: bytes = field(repr=False)

    @property
    def model_path(self) -> Path | None:
        """Path of model.onnx, when written.

        Example:
            >>> from gym_drex.fit.reward_net import RewardNet
            >>> net = RewardEnsemble([RewardNet(3, hidden=(4,), output="tanh")])
            >>> FitResult(Path("out"), {}, {}, net, b"").model_path
            PosixPath('out/model.onnx')
        """
        return None if self.out_dir is None else self.out_dir / MODEL_FILENAME

    def predict(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """Learned rewards ``R(s'[, a])`` of a batch, with the torch model.

        Example:
            >>> from gym_drex.fit.reward_net import RewardNet
            >>> net = RewardEnsemble([RewardNet(3, hidden=(4,), output="tanh")])
            >>> FitResult(None, {}, {}, net, b"").predict(np.zeros((2, 3), np.float32)).shape
            (2,)
        """
        with torch.no_grad():
            a = None if act is None else torch.as_tensor(np.asarray(act, np.float32))
            return self.reward(torch.as_tensor(np.asarray(obs, np.float32)), a).numpy()


def default_model_id(env_id: str) -> str:
    """``DREX-<Name>-v0`` for a base env id: module prefix, namespace and version dropped.

    Example:
        >>> default_model_id("HalfCheetah-v5"), default_model_id("my_pkg:ns/Custom-v2")
        ('DREX-HalfCheetah-v0', 'DREX-Custom-v0')
    """
    name = env_id.split(":", 1)[-1].split("/")[-1]
    name = re.sub(r"-v\d+$", "", name)
    return f"DREX-{name}-v0"


@mujoco_warnings_once()
def fit(
    demos: Demonstrations | str | os.PathLike,
    *,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    config: FitConfig | None = None,
    out_dir: str | os.PathLike | None = None,
    force: bool = False,
    model_id: str | None = None,
    progress: bool = False,
    command: str | None = None,
) -> FitResult:
    """Learn a reward function from demonstrations with D-REX and export it to ONNX.

    Args:
        demos: a :class:`Demonstrations` or the path of a demos.npz file, with at
            least :data:`~gym_drex.fit.checks.MIN_TRANSITIONS` (100) transitions.
        env_id: the env to roll out in; default ``demos.env_id``. The ``module:EnvId``
            form imports ``module`` first (for custom envs).
        env_kwargs: extra ``gym.make`` kwargs, over ``demos.env_kwargs``.
        config: what to fit; default ``FitConfig()`` (the improved preset).
        out_dir: folder to write model.onnx, card.json, report.json and report.png
            into (atomically: all or nothing); None writes nothing.
        force: replace an existing ``out_dir``, whole: an earlier model folder (one
            with card.json) or an empty folder, and not one holding ``demos``.
        model_id: the id the model registers as; default ``DREX-<Name>-v0``.
        progress: show a progress bar per stage.
        command: the command line that made this model, recorded in card.json.

    Returns:
        A :class:`FitResult`. A reward likely to be useless (it pays as much for
        holding the reset pose still as for the demos) gives a
        :class:`~gym_drex.fit.checks.FitWarning`, also listed in report.json.

    Example:
        >>> import pathlib, tempfile, gym_drex
        >>> cfg = FitConfig(noise_levels=3, rollouts_per_level=2, eval_rollouts_per_level=1,
        ...                 horizon=50, n_pairs=50, n_val_pairs=10, bc_max_epochs=2,
        ...                 reward_max_epochs=1)
        >>> demos = pathlib.Path(gym_drex.__file__).parents[1] / "tests/data/pendulum_demos.npz"
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "pendulum-model"
        >>> result = fit(demos, config=cfg, out_dir=out)
        >>> sorted(p.name for p in result.out_dir.iterdir())
        ['card.json', 'model.onnx', 'report.json', 'report.png']
        >>> result.card["id"], result.predict(np.zeros((2, 3))).shape
        ('DREX-Pendulum-v0', (2,))

    Raises:
        TypeError: if ``config`` is not a FitConfig, or ``demos`` neither
            Demonstrations nor a path.
        FileExistsError: if ``out_dir`` exists and ``force`` is false, or it is not a
            model folder (checked first).
        ValueError: if the demos are too few or do not fit the env
            (:class:`~gym_drex.demos.DemonstrationsError`), if the env or its action
            space cannot run ``config``, or if ``out_dir`` holds the demos file or is
            the working folder (force=True).
    """
    bar, times = _Progress(progress), {}
    with _held_warnings(bar) as caught:  # shown once the bars are closed
        task = _prepare(demos, env_id, env_kwargs, config, out_dir, force, model_id)
        config, env, act_space = task.config, task.env_id, task.act_space
        with _seeded(config.seed):
            with _timed(times, "bc"):  # 1. Behaviour cloning on the demonstrations.
                bar.phase("1/4 behaviour cloning", config.bc_max_epochs)
                bc = train_bc(*task.demos.transitions(), task.obs_space, act_space, config,
                              progress=bar.bc_epoch)  # fmt: skip
            with _timed(times, "rollouts"):  # 2. Noise injection: the clone, noisier and noisier.
                bar.phase("2/4 noisy rollouts", _n_rollouts(config))
                rollouts, held_out = noisy_rollouts(env, bc.policy.act, config, task.env_kwargs,
                                                    progress=bar.set)  # fmt: skip
            with _timed(times, "reward"):
                # 3. Automatic ranking: less noise is better; equal-length snippet pairs.
                still = []
                if config.still_pose:
                    still = still_pose_rollouts(env, config, act_space, task.env_kwargs)
                bank = SnippetBank(rollouts + still, config.use_action, act_space)
                train_pairs, val_pairs = rank_pairs(bank, config)
                # 4. Reward learning, then the constant offset.
                bar.phase("3/4 reward learning", config.reward_max_epochs)
                learned = train_reward(bank, train_pairs, val_pairs, config,
                                       progress=bar.reward_epoch)  # fmt: skip
                offset = apply_offset(learned.reward, bank, rollouts, config, env,
                                      task.env_kwargs)  # fmt: skip
        if isinstance(train_pairs, list):  # pairs_per_net: the report counts every net's
            train_pairs = Pairs.concat(train_pairs)
        stages = cards._stage_summary(bc, train_pairs, val_pairs, learned, offset)
        bar.phase("4/4 export and report", 2)
        return _export_and_report(task, learned.reward, bank, rollouts, held_out, stages,
                                  times, caught, bar, command)  # fmt: skip


@dataclass(frozen=True)
class _Task:
    """The checked inputs of a fit: ``config`` with its noise and offset resolved for
    the env (what ran, as the card records it)."""

    demos: Demonstrations
    env_id: str
    env_kwargs: dict[str, Any]
    config: FitConfig
    obs_space: gym.Space
    act_space: gym.Space
    model_id: str
    out_dir: Path | None
    force: bool


def _prepare(
    demos: Any, env_id: str | None, env_kwargs: dict[str, Any] | None, config: Any,
    out_dir: Any, force: bool, model_id: str | None,
) -> _Task:  # fmt: skip
    """Check every input before any work (see :mod:`gym_drex.fit.checks`)."""
    if config is not None and not isinstance(config, FitConfig):
        raise TypeError(
            f"`config` should be a FitConfig (FitConfig(), FitConfig(preset='drex'), ...) or "
            f"None. Received {type(config).__name__}: {config!r:.80}"
        )
    if not isinstance(demos, (Demonstrations, str, os.PathLike)):
        raise TypeError(
            f"`demos` should be Demonstrations or the path of a demos.npz file. Received "
            f"{type(demos).__name__}: {demos!r:.80}"
        )
    config = config or FitConfig()
    if model_id is not None:  # before any work: `models install` would refuse it after
        from gym_drex.store import _check_id

        _check_id(model_id, "`model_id`")
    if out_dir is not None:
        check_out_dir(Path(out_dir), force, None if isinstance(demos, Demonstrations) else demos)
    source = demos_source(demos)
    if not isinstance(demos, Demonstrations):
        demos = Demonstrations.load(demos)
    check_demos_size(demos, source)
    env_id = env_id or demos.env_id
    env_kwargs = {**demos.env_kwargs, **(env_kwargs or {})}
    env_spec(env_id)  # imports the module of a module:EnvId id, fails early if unknown
    obs_space, act_space = probe_env(env_id, env_kwargs, demos, config, source)
    box = isinstance(act_space, gym.spaces.Box)
    watched = watches_termination(env_id, config.method.fixed_horizon)
    config = dataclasses.replace(
        config,
        noise=config.noise or noise_for_actions(config.method.noise, box),
        offset=offset_for_env(config.offset or config.method.offset, watched),
    )
    return _Task(demos, env_id, env_kwargs, config, obs_space, act_space,
                 model_id or default_model_id(env_id), None if out_dir is None else Path(out_dir),
                 force)  # fmt: skip


def _export_and_report(
    task: _Task, reward: RewardEnsemble, bank: SnippetBank, rollouts: list, held_out: list,
    stages: dict[str, Any], times: dict[str, float], caught: list, bar: _Progress,
    command: str | None,
) -> FitResult:  # fmt: skip
    """Export the reward, check it, score it (the one place the true reward is read),
    and write the model folder."""
    config = task.config
    with _timed(times, "export"):
        meta = cards._metadata(task.model_id, task.env_id, task.env_kwargs, task.obs_space,
                               task.act_space, bank, config.use_action)  # fmt: skip
        proto, parity = export_reward(reward, bank, meta)
        bar.update(1)
    fid = cards._fidelity(reward, held_out, config.use_action, task.act_space)
    train_fid = cards._fidelity(reward, rollouts, config.use_action, task.act_space)
    idle = cards._idle(reward, task.env_id, task.env_kwargs, task.demos, config.use_action,
                       config.seed)  # fmt: skip
    useless = idle_warning(idle, config.still_pose, env_kind(task.env_id) == "terminating")
    if useless:
        warnings.warn(useless, FitWarning, stacklevel=2)
    times["total"] = sum(times.values())
    returns = task.demos.returns
    demo_returns = None if returns is None else [float(r) for r in returns]
    report = cards._report(
        model_id=task.model_id, env_id=task.env_id, config=config, times=times, stages=stages,
        held_out=fid, train_fid=train_fid, rollouts=rollouts, idle=idle, parity=parity,
        reward_offset=float(reward.offset), demo_returns=demo_returns,
        warnings=[str(w.message) for w in caught if issubclass(w.category, FitWarning)],
    )  # fmt: skip
    data = proto.SerializeToString()  # once: written, hashed and returned as is
    card = cards._card(meta=meta, config=config, report=report, data=data, command=command)
    if task.out_dir is not None:
        with atomic_dir(task.out_dir, force=task.force) as tmp:  # the folder appears whole
            (tmp / MODEL_FILENAME).write_bytes(data)
            (tmp / CARD_FILENAME).write_text(json.dumps(card, indent=2) + "\n")
            (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n")
            plot_report(
                tmp / "report.png", learned=fid["learned"], true=fid["true"],
                levels=fid["levels"], title=f"{task.model_id} on {task.env_id} (held-out rollouts)",
                demo_returns=None if demo_returns is None else np.array(demo_returns),
            )  # fmt: skip
    bar.update(1)
    return FitResult(task.out_dir, report, card, reward, data)


def _n_rollouts(config: FitConfig) -> int:
    """How many rollouts stage 2 runs: ranked and held out, at every level."""
    return config.noise_levels * (config.rollouts_per_level + config.eval_rollouts_per_level)


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed torch and pin its thread count and determinism, restoring them after."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(TORCH_THREADS)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(seed)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


@contextlib.contextmanager
def _timed(times: dict[str, float], stage: str) -> Iterator[None]:
    """Add the block's wall time to ``times[stage]``."""
    t = time.perf_counter()
    try:
        yield
    finally:
        times[stage] = times.get(stage, 0.0) + time.perf_counter() - t


@contextlib.contextmanager
def _held_warnings(bar: _Progress) -> Iterator[list[warnings.WarningMessage]]:
    """Hold the warnings raised inside and show each distinct one once, in order,
    after ``bar`` is closed, so that no warning lands inside a progress bar (MuJoCo
    repeats its notices for every env a fit makes). The filters in force decide what
    is shown; the fit's own warnings are held whatever they say, for report.json."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", FitWarning)
            yield caught
    finally:
        bar.close()
        seen = set()
        for w in caught:
            key = (w.category, str(w.message))
            if key not in seen:
                seen.add(key)
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


class _Progress:
    """One tqdm bar per stage when enabled; library code is silent otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar = None

    def phase(self, desc: str, total: int | None) -> None:
        self.close()
        if self.enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, leave=True, dynamic_ncols=True)

    def update(self, n: int = 1, **postfix: Any) -> None:
        if self.bar is not None:
            self.bar.update(n)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)

    def bc_epoch(self, epoch: int, val_loss: float) -> None:
        self.update(1, val_loss=f"{val_loss:.4f}")

    def reward_epoch(self, epoch: int, row: dict[str, Any]) -> None:
        self.update(1, val_acc=f"{row['val_accuracy']:.3f}")

    def set(self, value: int) -> None:
        if self.bar is not None:
            self.bar.update(value - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
