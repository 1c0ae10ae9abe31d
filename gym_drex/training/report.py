"""Stage 6: how good is the learned reward? Metrics and the paper's Figures 1-2.

The true reward appears here and only here (and in :mod:`gym_drex.training.rollouts`,
which records it): it is compared with the learned reward on held-out rollouts,
never fed back into learning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["pearson", "spearman", "fidelity", "plot_report"]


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
        >>> spearman(np.array([1.0, 2, 3, 4]), np.array([1.0, 3, 2, 4]))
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
