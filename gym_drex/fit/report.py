"""After the stages: how good is the learned reward? Metrics and the paper's Figures 1-2.

The true reward appears here and only here (and in :mod:`gym_drex.fit.rollouts`,
which records it): it is compared with the learned reward on held-out rollouts,
never fed back into learning. :func:`idle_scores`, what a reward pays for doing
nothing, reads no true reward; the fit warns when it is at least the demos' score
(:mod:`gym_drex.fit.checks`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["pearson", "spearman", "fidelity", "idle_scores", "plot_report", "library_versions"]


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation; NaN when either side is constant.

    Example:
        >>> pearson(np.array([1.0, 2, 3]), np.array([2.0, 4, 7]))
        0.99339...
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    _, inv, counts = np.unique(x[order], return_inverse=True, return_counts=True)
    ends = np.cumsum(counts)
    ranks = np.empty(len(x))
    ranks[order] = ((ends - counts + ends - 1) / 2)[inv]  # ties share their mean rank
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (Pearson of the ranks, ties averaged).

    Example:
        >>> round(spearman(np.array([1.0, 2, 3, 4]), np.array([1.0, 3, 2, 4])), 12)
        0.8
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    return pearson(_ranks(x), _ranks(y))


def fidelity(
    learned_returns: np.ndarray, true_returns: np.ndarray, levels: np.ndarray
) -> dict[str, Any]:
    """Correlations and per-level means of learned vs true returns of rollouts.

    Example:
        >>> f = fidelity(np.array([3.0, 2, 1]), np.array([30.0, 20, 5]), np.array([0, .5, .9]))
        >>> round(f["pearson"], 3), f["spearman"], len(f["per_level"])
        (0.993, 1.0, 3)
    """
    learned, true, levels = map(np.asarray, (learned_returns, true_returns, levels))
    per_level = []
    for lv in np.unique(levels):
        m = levels == lv
        per_level.append({
            "level": float(lv),
            "true_return_mean": float(true[m].mean()),
            "true_return_std": float(true[m].std()),
            "learned_return_mean": float(learned[m].mean()),
        })  # fmt: skip
    return {
        "pearson": pearson(learned, true),
        "spearman": spearman(learned, true),
        "n_trajectories": int(len(true)),
        "per_level": per_level,
    }


def idle_scores(
    reward: Callable[[np.ndarray, np.ndarray | None], np.ndarray],
    env: gym.Env,
    demo_obs: np.ndarray,
    demo_acts: np.ndarray | None = None,
    *,
    uses_action: bool = False,
    steps: int = 200,
    seed: int = 0,
) -> dict[str, Any] | None:
    """What a reward pays for doing nothing, per step, against the demonstrations.

    A reward that pays almost as much for standing still as for the demonstrator's
    behaviour gives PPO an easy optimum in an env that terminates on a fall: standing
    is safe and the rest earns little more (benchmarks/RESULTS.md, Hopper). Three
    per-step figures, none of which reads the true reward:

    - ``reset_pose``: the reward of the env's reset observation (``env.reset(seed)``),
      that is, of holding the start pose;
    - ``zero_action``: the mean reward of a rollout of the action closest to zero, for
      at most ``steps`` steps, ending where the env terminates;
    - ``demos``: the mean reward of the demonstrations' next observations;

    and ``ratio`` = reset_pose / demos (None unless demos > 0).

    Args:
        reward: ``reward(obs, act)`` -> rewards, for float32 batches of flattened next
            observations and actions (``act`` is None unless ``uses_action``).
        env: the env, with its standard termination; it is reset and stepped.
        demo_obs: flattened next observations of the demos, ``(N, obs_dim)``.
        demo_acts: the actions that led to them, when ``uses_action``.
        uses_action: whether the reward reads the action.
        steps: the zero-action rollout's length at most.
        seed: the reset seed.

    Returns:
        The dict above, or None where the action space is not a Box (there is no
        action that means "do nothing").

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("Pendulum-v1")
        >>> height = lambda obs, act: obs[:, 0]  # cos(angle): 1 when upright
        >>> demos = np.array([[1.0, 0.0, 0.0]] * 4, np.float32)
        >>> s = idle_scores(height, env, demos, steps=10)
        >>> s["demos"], s["zero_action_steps"], s["ratio"] == s["reset_pose"]
        (1.0, 10, True)
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"`steps` should be a positive integer. Received {steps!r}")
    act_space = env.action_space
    if not isinstance(act_space, gym.spaces.Box):
        return None
    if uses_action and demo_acts is None:
        raise ValueError("`demo_acts` is needed when `uses_action` is true; got None")
    null = np.clip(np.zeros(act_space.shape), act_space.low, act_space.high).astype(act_space.dtype)
    flat_null = null.reshape(1, -1).astype(np.float32)

    def score(obs: np.ndarray, acts: np.ndarray | None) -> float:
        obs = np.asarray(obs, np.float32).reshape(len(obs), -1)
        acts = None if not uses_action else np.asarray(acts, np.float32).reshape(len(obs), -1)
        return float(np.mean(reward(obs, acts)))

    obs0, _ = env.reset(seed=seed)
    flat0 = gym.spaces.flatten(env.observation_space, obs0)[None]
    reset_pose = score(flat0, flat_null)
    seen = []
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(null)
        seen.append(gym.spaces.flatten(env.observation_space, obs))
        if terminated or truncated:
            break
    zero_action = score(np.stack(seen), np.repeat(flat_null, len(seen), 0))
    demos = score(demo_obs, demo_acts)
    return {
        "reset_pose": reset_pose,
        "zero_action": zero_action,
        "zero_action_steps": len(seen),
        "demos": demos,
        "ratio": reset_pose / demos if demos > 0 else None,
    }


def plot_report(
    path: str | Path,
    *,
    learned: np.ndarray,
    true: np.ndarray,
    levels: np.ndarray,
    title: str,
    demo_returns: np.ndarray | None = None,
) -> None:
    """Write report.png: learned vs true return coloured by noise level (the paper's
    Figures 1-2) and both returns, standardised, against noise level.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.png"
        >>> plot_report(p, learned=np.arange(4.0), true=np.arange(4.0),
        ...             levels=np.linspace(0, .9, 4), title="t")
        >>> p.stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from gym_drex._format import atomic_write

    learned, true, levels = map(np.asarray, (learned, true, levels))
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    sc = a.scatter(true, learned, c=levels, cmap="viridis", s=18)
    fig.colorbar(sc, ax=a, label="noise level")
    a.set_xlabel("true return")
    a.set_ylabel("learned return")
    a.set_title(f"r = {pearson(learned, true):.3f}")
    if demo_returns is not None and len(demo_returns):
        a.axvline(float(np.mean(demo_returns)), color="k", ls="--", lw=1, label="demonstrator")
        a.legend(loc="best")

    def z(v: np.ndarray) -> np.ndarray:
        return (v - v.mean()) / (v.std() + 1e-12)

    for name, v in (("true", true), ("learned", learned)):
        lv = np.unique(levels)
        means = np.array([z(v)[levels == x].mean() for x in lv])
        b.plot(lv, means, marker="o", label=name)
    b.set_xlabel("noise level")
    b.set_ylabel("return (standardised)")
    b.legend()
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=90)
    plt.close(fig)


def library_versions(*extra: str) -> dict[str, str]:
    """The versions a result depends on: gym_drex, gymnasium, numpy, torch, Python,
    MuJoCo when installed, the importable modules named in ``extra``, and
    ``torch_cpu``, the instruction set of the CPU kernels torch dispatches to.

    A seeded fit reproduces bit for bit on the same versions and the same
    ``torch_cpu``. Another MuJoCo (4.0.1 against 4.1.0) simulates differently, so
    its rollouts and model differ; other CPU kernels (``ATEN_CPU_CAPABILITY=default``
    against AVX2 on one machine) round differently, so behaviour cloning stops at
    another epoch and the model differs too.

    Example:
        >>> v = library_versions("onnx")
        >>> {"gym_drex", "numpy", "torch", "python", "onnx", "torch_cpu"} <= set(v)
        True
    """
    import importlib
    import platform

    import torch

    import gym_drex

    out = {"gym_drex": gym_drex.__version__, "gymnasium": gym.__version__,
           "torch": torch.__version__, "numpy": np.__version__,
           "python": platform.python_version(),
           "torch_cpu": torch.backends.cpu.get_cpu_capability()}  # fmt: skip
    for name in ("mujoco", *extra):
        try:
            out[name] = str(importlib.import_module(name).__version__)
        except (ImportError, AttributeError):
            pass
    return out
