"""``gym_drex.fit``: demonstrations in, an ONNX reward model out.

The four D-REX stages read top to bottom in :func:`_fit_member`: behaviour cloning,
noise injection, automatic ranking into snippet pairs, reward learning. :func:`fit`
runs them once per fit (``FitConfig.n_fits``, usually one), averages the fits'
rewards, then exports and reports. Everything is seeded; nothing reads the env's
reward except the report.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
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

from gym_drex._format import CARD_FILENAME, MODEL_FILENAME, atomic_dir, space_to_json
from gym_drex.demos import Demonstrations
from gym_drex.fit._mujoco import mujoco_warnings_once
from gym_drex.fit.bc import train_bc
from gym_drex.fit.config import (
    TERMINATION_RULES,
    FitConfig,
    noise_for_actions,
    offset_for_env,
)
from gym_drex.fit.export import check_parity, to_onnx
from gym_drex.fit.preferences import Pairs, SnippetBank, _flat_actions, sample_pairs
from gym_drex.fit.report import fidelity, idle_scores, library_versions, plot_report
from gym_drex.fit.reward_net import RewardEnsemble, _evaluate, train_reward
from gym_drex.fit.rollouts import (
    Rollout,
    collect_rollouts,
    env_spec,
    flatten_obs,
    watches_termination,
)

__all__ = ["fit", "FitResult", "default_model_id"]


@dataclass
class FitResult:
    """What :func:`fit` produced.

    Attributes:
        out_dir: the model folder, or None when nothing was written.
        report: the contents of report.json (phase times, losses, accuracies,
            correlations, true return per noise level).
        card: the contents of card.json.
        reward: the trained torch reward (an ensemble of one or more nets).
        onnx_bytes: the serialised ONNX model.

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> res = FitResult(None, {}, {"id": "DREX-Pendulum-v0"},
        ...                 RewardEnsemble([RewardNet(3, hidden=(4,))]), b"")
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
            >>> net = RewardEnsemble([RewardNet(3, hidden=(4,))])
            >>> FitResult(Path("out"), {}, {}, net, b"").model_path
            PosixPath('out/model.onnx')
        """
        return None if self.out_dir is None else self.out_dir / MODEL_FILENAME

    def predict(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """Learned rewards ``R(s'[, a])`` of a batch, with the torch model.

        Example:
            >>> from gym_drex.fit.reward_net import RewardNet
            >>> res = FitResult(None, {}, {}, RewardEnsemble([RewardNet(3, hidden=(4,))]), b"")
            >>> res.predict(np.zeros((2, 3), np.float32)).shape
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


@contextlib.contextmanager
def _seeded(seed: int, threads: int) -> Iterator[None]:
    """Seed torch and pin its thread count and determinism, restoring them after."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(seed)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


class _Progress:
    """One tqdm bar per phase when enabled; library code is silent otherwise."""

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

    def set(self, value: int) -> None:
        if self.bar is not None:
            self.bar.update(value - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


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
        demos: a :class:`Demonstrations` or the path of a demos.npz file.
        env_id: the env to roll out in; default ``demos.env_id``. The ``module:EnvId``
            form imports ``module`` first (for custom envs).
        env_kwargs: extra ``gym.make`` kwargs, over ``demos.env_kwargs``.
        config: the knobs; default :meth:`FitConfig.improved`.
        out_dir: folder to write model.onnx, card.json, report.json and report.png
            into (atomically: all or nothing); None writes nothing.
        force: replace an existing ``out_dir``, whole: an earlier model folder (one
            with card.json) or an empty folder, and not one holding ``demos``.
        model_id: the id the model registers as; default ``DREX-<Name>-v0``.
        progress: show a progress bar per phase.
        command: the command line that made this model, recorded in card.json.

    Returns:
        A :class:`FitResult`.

    Example:
        >>> import pathlib, tempfile, gym_drex
        >>> cfg = FitConfig(noise_levels=3, rollouts_per_level=2, eval_rollouts_per_level=1,
        ...                 horizon=40, snippet_length=10, n_pairs=50, n_val_pairs=10,
        ...                 reward_hidden=(8,), bc_hidden=(8,), bc_max_epochs=2,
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
        gym_drex.demos.DemonstrationsError: if the demos do not fit the env.
        ValueError: if ``config.fit_tries`` > 1 and the env's actions are not a Box; if
            ``out_dir`` holds the demos file or is the working folder (force=True).
    """
    if config is not None and not isinstance(config, FitConfig):
        raise TypeError(
            f"`config` should be a FitConfig (FitConfig.improved(), FitConfig.drex(), or "
            f"FitConfig(...)) or None. Received {type(config).__name__}: {config!r:.80}"
        )
    if not isinstance(demos, (Demonstrations, str, os.PathLike)):
        raise TypeError(
            f"`demos` should be Demonstrations or the path of a demos.npz file. Received "
            f"{type(demos).__name__}: {demos!r:.80}"
        )
    config = config or FitConfig.improved()
    if model_id is not None:  # before any work: `models install` would refuse it after
        from gym_drex.store import _check_id

        _check_id(model_id, "`model_id` (--model-id)")
    if out_dir is not None:
        _check_out_dir(Path(out_dir), force, None if isinstance(demos, Demonstrations) else demos)
    source = "<memory>"
    if not isinstance(demos, Demonstrations):
        source = str(demos)
        demos = Demonstrations.load(demos)
    env_id = env_id or demos.env_id
    env_kwargs = {**demos.env_kwargs, **(env_kwargs or {})}
    env_spec(env_id)  # imports the module of a module:EnvId id, fails early if unknown
    try:
        probe = gym.make(env_id, **env_kwargs)
    except TypeError as e:  # a kwarg the env does not take
        raise ValueError(
            f"`env_kwargs` {env_kwargs} should be keyword arguments {env_id} takes: {e}"
        ) from None
    obs_space, act_space = probe.observation_space, probe.action_space
    if not isinstance(act_space, (gym.spaces.Box, gym.spaces.Discrete)):
        probe.close()
        raise ValueError(
            f"{env_id} should have a Box or Discrete action space for the fit (behaviour "
            f"cloning and the noise act on these). Received {act_space}"
        )
    try:
        demos.validate(probe, min_length=1, source=source)
    finally:
        probe.close()
    if (config.still_pose_level is not None and config.use_action
            and not isinstance(act_space, gym.spaces.Box)):  # fmt: skip
        raise ValueError(
            "`still_pose_level` with `use_action` needs a Box action space (zero actions "
            f"mean holding still); {env_id} has {type(act_space).__name__} actions"
        )
    if config.fit_tries > 1 and not isinstance(act_space, gym.spaces.Box):
        raise ValueError(
            f"`fit_tries` {config.fit_tries} ranks the tries by their idle ratio (report.json "
            f"`idle`), measured only with a Box action space; {env_id} has "
            f"{type(act_space).__name__} actions, so use fit_tries=1"
        )
    # The absorbing offset needs rollouts that pass a termination: the card records
    # the rule that ran.
    offset = offset_for_env(config.offset, watches_termination(env_id, config.fixed_horizon))
    config = dataclasses.replace(config, offset=offset)
    noise = noise_for_actions(config.noise, isinstance(act_space, gym.spaces.Box))
    if noise != config.noise:  # recorded in the card's config
        warnings.warn(
            f"{env_id} has {type(act_space).__name__} actions and `noise` {config.noise!r} "
            f"needs a Box action space: using noise={noise!r}",
            stacklevel=3,  # the caller of fit, past mujoco_warnings_once's frame
        )
        config = dataclasses.replace(config, noise=noise)
    if config.noise != "epsilon" and not isinstance(act_space, gym.spaces.Box):
        raise ValueError(
            f"`noise` {config.noise!r} needs a Box action space; {env_id} has "
            f"{type(act_space).__name__} actions, so use noise='epsilon' (--noise epsilon)"
        )
    model_id = model_id or default_model_id(env_id)
    bar = _Progress(progress)
    members, tries = [], None
    if config.fit_tries > 1:  # one fit kept of several (n_fits is 1)
        members, tries = _try_fits(demos, env_id, env_kwargs, config, obs_space, act_space, bar)
    else:
        for k, seed in enumerate(config.fit_seeds):
            tag = "" if config.n_fits == 1 else f"fit {k + 1}/{config.n_fits} "
            cfg_k = dataclasses.replace(config, seed=seed, n_fits=1)
            members.append(_fit_member(demos, env_id, env_kwargs, cfg_k, obs_space, act_space,
                                       bar, tag))  # fmt: skip
    with _seeded(config.seed, config.torch_threads):
        m0 = members[0]
        times = {k: sum(m.times[k] for m in members) for k in m0.times}
        reward = m0.learned.reward
        if len(members) > 1:  # the mean of the fits' rewards, offsets included
            offset = float(np.mean([float(m.learned.reward.offset) for m in members]))
            reward = RewardEnsemble([n for m in members for n in m.learned.reward.nets], offset)
        rollouts = [r for m in members for r in m.rollouts]
        held_out = [r for m in members for r in m.held_out]

        # 5. Export to ONNX, checked against torch.
        t = time.perf_counter()
        bar.phase("4/4 export and report", 2)
        uses_action = config.use_action
        bank = m0.bank
        act_dim = 0 if bank.acts is None else int(bank.acts.shape[-1])
        meta = {
            "id": model_id,
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "obs_space": space_to_json(obs_space),
            "act_space": space_to_json(act_space),
            "obs_dim": str(bank.obs.shape[-1]),
            "act_dim": str(act_dim),
            "uses_action": "true" if uses_action else "false",
            "reward_convention": "next_obs",
            "gym_drex_version": _version(),
        }  # fmt: skip
        proto = to_onnx(reward, meta)
        probe_obs, probe_act = [], []
        for m in members:
            every = max(1, m.bank.obs.size // 20000)
            probe_obs.append(m.bank.obs.reshape(-1, m.bank.obs.shape[-1])[::every])
            if m.bank.acts is not None:
                probe_act.append(m.bank.acts.reshape(-1, act_dim)[::every])
        parity = check_parity(reward, proto, np.concatenate(probe_obs),
                              np.concatenate(probe_act) if probe_act else None)  # fmt: skip
        bar.update(1)
        times["export"] = time.perf_counter() - t

        # 6. Report: true reward used here, for the first and only time.
        fid = _fidelity(reward, held_out, uses_action, act_space)
        train_fid = _fidelity(reward, rollouts, uses_action, act_space)
        # What the reward pays for doing nothing (no true reward read).
        idle = _idle(reward, env_id, env_kwargs, demos, uses_action, config.seed)
        parts = _stage_summary(m0) if len(members) == 1 else _averaged_summary(
            members, reward, config)  # fmt: skip
    bar.close()
    times["total"] = sum(times.values())
    demo_returns = None if demos.returns is None else [float(r) for r in demos.returns]
    report = {
        "model_id": model_id,
        "env_id": env_id,
        "times_s": {k: round(v, 3) for k, v in times.items()},
        **{k: parts[k] for k in ("bc", "pairs", "pair_accuracy", "reward")},
        "held_out": {k: fid[k] for k in ("pearson", "spearman", "n_trajectories", "per_level")},
        "train_rollouts": {k: train_fid[k] for k in ("pearson", "spearman", "n_trajectories")},
        "rollout_lengths": {"mean": float(np.mean([r.length for r in rollouts])),
                            "min": int(min(r.length for r in rollouts)),
                            # rollouts that ran past the env's termination (offset)
                            "ended": sum(r.ended is not None for r in rollouts)},
        "idle": idle,
        "onnx_parity_max_abs_diff": parity,
        "reward_offset": float(reward.offset),
        "offset": parts["offset"],
        **({"fits": parts["fits"]} if "fits" in parts else {}),
        **({"tries": tries} if tries is not None else {}),
        "demo_returns": demo_returns,
        "config": config.to_dict(),
        "versions": library_versions("onnx", "onnxruntime"),
    }  # fmt: skip
    card = {
        "schema_version": 1,
        "id": model_id,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        # the base env's registered time limit, which the DREX id carries; read by
        # registration so that a module:EnvId base needs no import at `import gym_drex`
        "max_episode_steps": env_spec(env_id).max_episode_steps,
        "obs_space": meta["obs_space"],
        "act_space": meta["act_space"],
        "uses_action": uses_action,
        "reward_convention": "next_obs",
        "reward_offset": float(reward.offset),
        "reward_offset_rule": parts["offset"]["rule"],
        "fit_config": config.to_dict(),
        "seed": config.seed,
        "metrics": {
            "pair_accuracy": parts["pair_accuracy"]["val"],
            "pair_accuracy_train": parts["pair_accuracy"]["train"],
            "pearson": fid["pearson"],
            "spearman": fid["spearman"],
            "bc_val_loss": parts["bc"]["val_loss"],
            "demo_returns": demo_returns,
            "demo_mean_return": None if demo_returns is None else float(np.mean(demo_returns)),
        },
        "fit_time_s": round(times["total"], 1),
        "gym_drex_version": _version(),
    }
    if command:
        card["command"] = command
    data = proto.SerializeToString()  # once: written, hashed and returned as is
    card["sha256"] = hashlib.sha256(data).hexdigest()
    written = None
    if out_dir is not None:
        with atomic_dir(out_dir, force=force) as tmp:  # the folder appears whole or not
            (tmp / MODEL_FILENAME).write_bytes(data)
            (tmp / CARD_FILENAME).write_text(json.dumps(_clean(card), indent=2) + "\n")
            (tmp / "report.json").write_text(json.dumps(_clean(report), indent=2) + "\n")
            plot_report(
                tmp / "report.png", learned=fid["learned"], true=fid["true"],
                levels=fid["levels"], title=f"{model_id} on {env_id} (held-out rollouts)",
                demo_returns=None if demo_returns is None else np.array(demo_returns),
            )  # fmt: skip
        written = Path(out_dir)
    bar.update(1)
    return FitResult(written, _clean(report), _clean(card), reward, data)


def _check_out_dir(out: Path, force: bool, demos_path: Any) -> None:
    """Refuse, before any work, an ``out_dir`` that ``force`` must not replace.

    The folder is replaced whole (it appears complete or not at all), so it must be a
    new folder or an earlier model folder, and must not hold the demos being fit.
    """
    if not out.exists():
        return
    if not force:
        raise FileExistsError(
            f"`out_dir` {str(out)!r} already exists; pass force=True (--force) to replace it"
        )
    where = out.resolve()
    if where == Path.cwd().resolve() or where in Path.cwd().resolve().parents:
        raise ValueError(
            f"`out_dir` should be a model folder to write. Received {str(out)!r}, the working "
            f"folder or one above it, which force=True would replace whole"
        )
    if demos_path is not None:
        demos_file = Path(demos_path).expanduser().resolve()
        if demos_file == where or where in demos_file.parents:
            raise ValueError(
                f"`out_dir` {str(out)!r} holds the demos being fit ({str(demos_path)!r}), "
                f"and force=True replaces the folder whole; write the model elsewhere"
            )
    if not out.is_dir() or (
        not (out / CARD_FILENAME).is_file() and next(out.iterdir(), None) is not None
    ):
        raise FileExistsError(
            f"`out_dir` {str(out)!r} should be a new folder or a model folder (with "
            f"{CARD_FILENAME}) for force=True to replace; it is "
            f"{'a folder of other files' if out.is_dir() else 'a file'}"
        )


@dataclass
class _Member:
    """One fit's stages 1-4 (what :func:`fit` averages when ``n_fits`` > 1)."""

    bc: Any
    rollouts: list[Rollout]
    held_out: list[Rollout]
    bank: SnippetBank
    train_pairs: Any
    val_pairs: Any
    learned: Any
    offset_info: dict[str, Any]
    times: dict[str, float]


def _fit_member(
    demos: Demonstrations, env_id: str, env_kwargs: dict[str, Any], config: FitConfig,
    obs_space: gym.Space, act_space: gym.Space, bar: _Progress, tag: str,
) -> _Member:  # fmt: skip
    """Stages 1-4 of :func:`fit` at ``config.seed``: BC, rollouts, pairs, reward net."""
    times: dict[str, float] = {}
    with _seeded(config.seed, config.torch_threads):
        # 1. Behaviour cloning on the demonstrations.
        t = time.perf_counter()
        s, a = demos.transitions()
        bar.phase(f"{tag}1/4 behaviour cloning", config.bc_max_epochs)
        bc = train_bc(
            s, a, obs_space, act_space, hidden=config.bc_hidden, lr=config.bc_lr,
            batch_size=config.bc_batch_size, max_epochs=config.bc_max_epochs,
            patience=config.bc_patience, val_fraction=config.bc_val_fraction,
            rng=np.random.default_rng([config.seed, 1]),
            progress=lambda e, v: bar.update(1, val_loss=f"{v:.4f}"),
        )  # fmt: skip
        times["bc"] = time.perf_counter() - t

        # 2. Noise injection: rollouts of the cloned policy at every noise level.
        t = time.perf_counter()
        levels = np.repeat(config.levels, config.rollouts_per_level)
        eval_levels = np.repeat(config.levels, config.eval_rollouts_per_level)
        bar.phase(f"{tag}2/4 noisy rollouts", len(levels) + len(eval_levels))
        roll = dict(
            noise=config.noise, horizon=config.horizon, fixed_horizon=config.fixed_horizon,
            env_kwargs=env_kwargs, n_envs=config.n_envs,
        )  # fmt: skip
        rollouts = collect_rollouts(
            env_id, bc.policy.act, levels.tolist(), seed=config.seed * 1_000_003, progress=bar.set,
            **roll,
        )  # fmt: skip
        # Held-out rollouts, from other env seeds, only for the fidelity report.
        held_out = collect_rollouts(
            env_id, bc.policy.act, eval_levels.tolist(), seed=config.seed * 1_000_003 + 500_000,
            progress=lambda n: bar.set(len(levels) + n), **roll,
        )  # fmt: skip
        times["rollouts"] = time.perf_counter() - t

        # 3. Automatic ranking: less noise is better; equal-length snippet pairs.
        t = time.perf_counter()
        still: list[Rollout] = []
        if config.still_pose_level is not None:
            still = _still_rollouts(env_id, env_kwargs, config, act_space)
        bank = SnippetBank(rollouts + still, use_action=config.use_action, act_space=act_space)
        rng = np.random.default_rng([config.seed, 2])
        pair_kw = dict(snippet_length=config.snippet_length, margin=config.noise_margin, rng=rng,
                       short=config.short_rollouts)  # fmt: skip
        # Validation pairs come from rollouts no training pair uses (the last rollout of
        # each level), so early stopping and the reported accuracy are out of sample.
        is_val = _validation_rollouts(len(bank.lengths), config.rollouts_per_level)
        lengths_tr = np.where(is_val, 0, bank.lengths)
        lengths_va = np.where(is_val, bank.lengths, 0)
        train_pairs = sample_pairs(bank.levels, lengths_tr, n_pairs=config.n_pairs, **pair_kw)
        val_pairs = sample_pairs(bank.levels, lengths_va, n_pairs=config.n_val_pairs, **pair_kw)
        if config.pairs_per_net and config.ensemble_size > 1:  # net 0 keeps the shared set
            train_pairs = [train_pairs] + [
                sample_pairs(bank.levels, lengths_tr, n_pairs=config.n_pairs, **pair_kw)
                for _ in range(config.ensemble_size - 1)
            ]

        # 4. Reward learning (T-REX loss with the improvements of FitConfig).
        bar.phase(f"{tag}3/4 reward learning", config.reward_max_epochs)
        learned = train_reward(
            bank, train_pairs, val_pairs, snippet_length=config.snippet_length,
            ensemble_size=config.ensemble_size, hidden=config.reward_hidden,
            output=config.output, normalize_input=config.normalize_input, gamma=config.gamma,
            eta=config.eta, clip=config.clip, lr=config.reward_lr,
            weight_decay=config.reward_weight_decay, batch_size=config.reward_batch_size,
            max_epochs=config.reward_max_epochs, patience=config.reward_patience,
            min_delta=config.reward_min_delta, decay_biases=config.decay_biases,
            rng=np.random.default_rng([config.seed, 3]),
            progress=lambda e, row: bar.update(1, val_acc=f"{row['val_accuracy']:.3f}"),
        )  # fmt: skip
        offset_info: dict[str, Any] = {"rule": "none"}
        if config.nonnegative:
            start = None
            if config.offset == "lifted":
                start = _start_score(learned.reward, env_id, env_kwargs, obs_space,
                                     config.use_action)  # fmt: skip
            offset_info = _offset(learned.reward, bank, config.output, config.offset, rollouts,
                                  start=start)  # fmt: skip
            learned.reward.offset.fill_(offset_info["value"])
        times["reward"] = time.perf_counter() - t

    if isinstance(train_pairs, list):  # pairs_per_net: the report counts every net's pairs
        train_pairs = Pairs.concat(train_pairs)
    return _Member(bc, rollouts, held_out, bank, train_pairs, val_pairs, learned, offset_info,
                   times)


def _try_fits(
    demos: Demonstrations, env_id: str, env_kwargs: dict[str, Any], config: FitConfig,
    obs_space: gym.Space, act_space: gym.Space, bar: _Progress,
) -> tuple[list[_Member], dict[str, Any]]:  # fmt: skip
    """``fit_tries``: the single fit at each of :attr:`FitConfig.try_seeds`, and the one
    whose reward pays least for holding the reset pose against the demos (the lowest
    :func:`idle_scores` ratio, reset seed ``config.seed`` for every try, so the ratios
    compare) kept. A try without a ratio (demos scoring <= 0, or a reward that is NaN
    at the reset pose) is never kept over one with a ratio; with none, the first try
    is kept, with a warning. Ties keep the earlier try. Besides the try being fitted,
    only the best so far is held in memory.

    Returns the kept fit (a one-member list, its ``times`` the sums over every try,
    so the report's times are what the fit cost) and the report's ``tries`` entry.
    """
    times: dict[str, float] = {}
    kept: _Member | None = None
    kept_key: tuple[bool, float] = (True, math.inf)
    kept_seed = config.seed
    rows = []
    for k, seed in enumerate(config.try_seeds):
        cfg_k = dataclasses.replace(config, seed=seed, fit_tries=1)
        m = _fit_member(demos, env_id, env_kwargs, cfg_k, obs_space, act_space, bar,
                        f"try {k + 1}/{config.fit_tries} ")  # fmt: skip
        t = time.perf_counter()
        with _seeded(config.seed, config.torch_threads):  # as the report's idle entry
            idle = _idle(m.learned.reward, env_id, env_kwargs, demos, config.use_action,
                         config.seed)  # fmt: skip
        m.times["reward"] += time.perf_counter() - t  # choosing is part of reward learning
        for stage, v in m.times.items():
            times[stage] = times.get(stage, 0.0) + v
        ratio = None if idle is None else idle["ratio"]
        if ratio is not None and not math.isfinite(ratio):  # a NaN reward: no ratio
            ratio = None
        rows.append({"seed": seed, "idle_ratio": ratio,
                     "pair_accuracy": m.learned.val_accuracy,
                     "time_s": round(sum(m.times.values()), 3),
                     "offset": m.offset_info["value"] if "value" in m.offset_info else None})
        key = (ratio is None, math.inf if ratio is None else ratio)
        if kept is None or key < kept_key:
            kept, kept_key, kept_seed = m, key, seed
        del m  # the tries not kept are not held while the next one fits
    if kept_key[0]:
        warnings.warn(
            f"`fit_tries` {config.fit_tries}: no try has an idle ratio (it needs Box "
            f"actions and demos the reward scores above 0); keeping the first, seed "
            f"{config.seed}", stacklevel=3,
        )  # fmt: skip
    kept.times = times
    return [kept], {"rule": "lowest idle ratio", "kept_seed": kept_seed, "tried": rows}


def _stage_summary(m: _Member) -> dict[str, Any]:
    """The report's figures of one fit's stages (BC, pairs, reward learning, offset)."""
    bc, learned = m.bc, m.learned
    return {
        "bc": {"train_loss": bc.train_loss, "val_loss": bc.val_loss, "epochs": bc.epochs},
        "pairs": {"train": len(m.train_pairs), "val": len(m.val_pairs)},
        "pair_accuracy": {"train": learned.train_accuracy, "val": learned.val_accuracy},
        "reward": {"val_loss": learned.val_loss, "epochs": learned.epochs,
                   "history": learned.history},
        "offset": m.offset_info,
    }  # fmt: skip


def _averaged_summary(
    members: list[_Member], reward: RewardEnsemble, config: FitConfig
) -> dict[str, Any]:
    """The report's figures of ``n_fits`` > 1: the averaged reward's pair accuracy on
    every fit's pairs (equal counts, so a plain mean), the fits' BC losses averaged,
    and each fit's own figures under ``fits``. The average has no loss of its own (the
    fits were trained apart), so ``reward.val_loss`` is None."""
    ev = [[_evaluate(reward, m.bank, p, config.snippet_length, config.gamma, config.eta,
                     config.clip) for p in (m.train_pairs, m.val_pairs)]
          for m in members]  # fmt: skip
    fits = [{"seed": seed, **_stage_summary(m)}
            for seed, m in zip(config.fit_seeds, members, strict=True)]  # fmt: skip
    return {
        "bc": {"train_loss": float(np.mean([m.bc.train_loss for m in members])),
               "val_loss": float(np.mean([m.bc.val_loss for m in members])),
               "epochs": [m.bc.epochs for m in members]},
        "pairs": {"train": sum(len(m.train_pairs) for m in members),
                  "val": sum(len(m.val_pairs) for m in members)},
        "pair_accuracy": {"train": float(np.mean([e[0][1] for e in ev])),
                          "val": float(np.mean([e[1][1] for e in ev]))},
        "reward": {"val_loss": None, "epochs": [m.learned.epochs for m in members],
                   "history": None},
        "offset": {"rule": "none" if not config.nonnegative else "mean",
                   "value": float(reward.offset)},
        "fits": fits,
    }  # fmt: skip


def _still_rollouts(
    env_id: str, env_kwargs: dict[str, Any], config: FitConfig, act_space: gym.Space
) -> list[Rollout]:
    """``rollouts_per_level`` rollouts that hold a reset pose still for the horizon,
    with zero actions, at noise level ``still_pose_level``. Each is one reset
    observation repeated (other env seeds than the noisy rollouts'); no step is run, so
    no reward, true or learned, is read. They join the bank, so they also enter the
    reward net's input standardisation (5 of 105 rollouts with the preset's counts).
    """
    # fit() has refused use_action with a non-Box space before any work.
    env = gym.make(env_id, **env_kwargs)
    try:
        out = []
        for k in range(config.rollouts_per_level):
            obs, _ = env.reset(seed=config.seed * 1_000_003 + 900_000 + k)
            flat = flatten_obs(env.observation_space, obs)
            h = config.horizon
            # Read only with use_action (Box, checked above); Dict/Tuple spaces have no
            # shape, and their placeholder is never looked at.
            acts = np.zeros((h, *(act_space.shape or ())), dtype=act_space.dtype or np.float32)
            out.append(Rollout(np.tile(flat, (h + 1, 1)), acts, np.zeros(h),
                               float(config.still_pose_level), h))  # fmt: skip
        return out
    finally:
        env.close()


def _validation_rollouts(n: int, per_level: int) -> np.ndarray:
    """Mask of the rollouts kept for validation pairs: the last of each level.

    With a single rollout per level there is nothing to hold out, and validation
    pairs share rollouts with training pairs (a warning says so).
    """
    mask = np.zeros(n, bool)
    if per_level >= 2:
        mask[per_level - 1 :: per_level] = True
    else:
        import warnings

        warnings.warn(
            "`rollouts_per_level` is 1, so validation pairs share rollouts with training "
            "pairs; use 2 or more for out-of-sample validation",
            stacklevel=3,
        )
        mask[:] = False
    return mask


#: Offset "lifted": how far above 0 the noisier rollouts (before termination) and a
#: starting policy's states score, in standard deviations of the former's rewards.
LIFT_MARGIN = 0.05


def _offset(
    reward: RewardEnsemble, bank: SnippetBank, output: str, rule: str, rollouts: list[Rollout],
    start: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The constant added to the trained reward (``FitConfig.offset``), as ``value``,
    with the rule that set it and the figures it was checked on.

    ``"absorbing"``: minus the mean reward of the next-observations after each
    rollout's ``ended`` step. A terminating env shows PPO none of those states, so
    ending an episode is then worth what the rollouts' post-termination states scored.
    It is kept only if the noisier half of the rollouts (noise level at or above the
    median) scores above 0 on average before their termination: PPO starts as a poor
    policy, and if ending an episode pays for one, it learns to end episodes (on
    Walker2d it fell at once; README). Otherwise, or without post-termination states,
    the rule is ``"floor"``: 1 for tanh, else minus the smallest reward over the
    rollouts' observations (>= 0 wherever the rollouts went).

    ``"lifted"``: the absorbing constant, made continuous where that guard would
    switch to the floor (all or nothing: Walker2d at -0.139 and a Hopper fit at
    -0.003 both got +1, on which PPO stood). Where the guard fires, it is raised just
    until the noisier half scores :data:`LIFT_MARGIN` standard deviations of its
    rewards above 0 a step before termination. Then, with ``start`` (the raw reward
    of what a starting policy sees: the lower of the reset pose held and the
    zero-action rollout, :func:`_start_score`), it is lifted further until that
    scores the same margin. It never goes above the floor. A fit whose absorbing
    constant passes both tests keeps it (rule ``"absorbing"``, the same model).
    """
    steps = np.arange(bank.obs.shape[1])[None, :]
    real = steps < bank.lengths[:, None]  # no padding
    real[len(rollouts) :] = False  # bank rows past the rollouts: the still pose, not play
    info: dict[str, Any] = {}
    if rule in TERMINATION_RULES:
        ended = np.full(len(bank.lengths), bank.obs.shape[1])
        ended[: len(rollouts)] = [bank.obs.shape[1] if r.ended is None else r.ended
                                  for r in rollouts]  # fmt: skip
        after = (steps >= ended[:, None]) & real
        if after.any():
            value = -float(_raw_reward(reward, bank, after).mean())
            noisier = (bank.levels >= np.median(bank.levels[: len(rollouts)]))[:, None]
            pre = _raw_reward(reward, bank, real & ~after & noisier)
            if not pre.size:  # nothing to check the guard on (and, for "lifted", to lift by)
                warnings.warn(
                    f"`offset` {rule!r}: the noisier half of the rollouts ends before any "
                    f"step, so whether ending an episode pays cannot be checked: using "
                    f"offset='floor'",
                    stacklevel=3,
                )
                return {"rule": "floor", "value": _floor(reward, bank, output, real)}
            before = float(pre.mean()) + value
            info = {"noisier_half_before_termination": before}
            if rule == "lifted":
                floor = _floor(reward, bank, output, real)
                return _lifted(value, before, pre, start, floor)
            if before > 0:
                return {"rule": "absorbing", "value": value, **info}
            warnings.warn(
                f"`offset` 'absorbing' would score the noisier half of the rollouts "
                f"{before:.3f} a step before their termination, so ending an episode "
                f"would pay: using offset='floor'",
                stacklevel=3,
            )
    return {"rule": "floor", "value": _floor(reward, bank, output, real), **info}


def _floor(reward: RewardEnsemble, bank: SnippetBank, output: str, real: np.ndarray) -> float:
    """Offset ``"floor"``: 1 for tanh, else minus the smallest raw reward on ``real``."""
    return 1.0 if output == "tanh" else -float(_raw_reward(reward, bank, real).min())


def _lifted(
    value: float, before: float, pre: np.ndarray, start: float | None, floor: float
) -> dict[str, Any]:
    """Offset ``"lifted"`` from the absorbing constant ``value``: ``before`` is what
    the noisier half then scores a step before termination, ``pre`` its raw rewards
    there, ``start`` a starting policy's raw score (None: not checked)."""
    least = LIFT_MARGIN * float(pre.std())
    lifted = value if before > 0 else -float(pre.mean()) + least
    if start is not None:
        lifted += max(0.0, least - (start + lifted))
    lifted = min(lifted, floor)
    info = {"noisier_half_before_termination": float(pre.mean()) + lifted,
            "start": None if start is None else start + lifted}  # fmt: skip
    if lifted == value:
        return {"rule": "absorbing", "value": value, **info}
    return {"rule": "lifted", "value": lifted, "absorbing": value, "guard": before,
            "least": least, "floor": floor, **info}  # fmt: skip


def _start_score(
    reward: RewardEnsemble, env_id: str, env_kwargs: dict[str, Any], obs_space: gym.Space,
    uses_action: bool,
) -> float | None:  # fmt: skip
    """The raw reward (no offset) of what a starting policy sees, for offset
    ``"lifted"``: the lower of the reset pose held and the zero-action rollout
    (:func:`idle_scores`, reset seed 0, the env with its own termination). None where
    the actions are not a Box (no action means "do nothing"). No true reward is read.
    """

    def raw(obs: np.ndarray, act: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            a = None if act is None else torch.as_tensor(act)
            return reward.members(torch.as_tensor(obs), a).mean(0).numpy()

    env = gym.make(env_id, **env_kwargs)
    try:
        act_dim = gym.spaces.flatdim(env.action_space)
        dummy_obs = np.zeros((1, gym.spaces.flatdim(obs_space)), np.float32)
        dummy_act = np.zeros((1, act_dim), np.float32) if uses_action else None
        # only the two start figures are read; the dummy demos fill the third
        idle = idle_scores(raw, env, dummy_obs, dummy_act, uses_action=uses_action, seed=0)
    finally:
        env.close()
    return None if idle is None else min(idle["reset_pose"], idle["zero_action"])


def _raw_reward(reward: RewardEnsemble, bank: SnippetBank, mask: np.ndarray) -> np.ndarray:
    """The reward without its offset on the bank's steps where ``mask`` is set."""
    with torch.no_grad():
        obs = torch.as_tensor(bank.obs[mask])
        act = None if bank.acts is None else torch.as_tensor(bank.acts[mask])
        return (reward(obs, act) - reward.offset).double().numpy()


def _fidelity(
    reward: RewardEnsemble, rollouts: list[Rollout], uses_action: bool, act_space=None
) -> dict[str, Any]:
    if not rollouts:
        nan = float("nan")
        return {"pearson": nan, "spearman": nan, "n_trajectories": 0, "per_level": [],
                "learned": np.zeros(0), "true": np.zeros(0), "levels": np.zeros(0)}  # fmt: skip
    learned = []
    with torch.no_grad():
        for r in rollouts:
            n = len(r.acts)
            o = torch.as_tensor(r.obs[1 : n + 1])
            a = torch.as_tensor(_flat_actions(act_space, r.acts[:n])) if uses_action else None
            learned.append(float(reward(o, a).sum()))
    learned = np.array(learned)
    true = np.array([r.true_return for r in rollouts])
    levels = np.array([r.level for r in rollouts])
    out = fidelity(learned, true, levels)
    out.update(learned=learned, true=true, levels=levels)
    return out


def _idle(
    reward: RewardEnsemble,
    env_id: str,
    env_kwargs: dict[str, Any],
    demos: Demonstrations,
    uses_action: bool,
    seed: int,
) -> dict[str, Any] | None:
    """:func:`idle_scores` of the torch reward, in the env with its own termination."""

    def predict(obs: np.ndarray, act: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            a = None if act is None else torch.as_tensor(act)
            return reward(torch.as_tensor(obs), a).double().numpy()

    demo_obs, demo_acts = demos.scored_steps()
    env = gym.make(env_id, **env_kwargs)
    try:
        return idle_scores(predict, env, demo_obs, demo_acts, uses_action=uses_action, seed=seed)
    finally:
        env.close()


def _clean(obj: Any) -> Any:
    """NaN -> None and numpy scalars -> Python, so the JSON is strict."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _version() -> str:
    from gym_drex import __version__

    return __version__
