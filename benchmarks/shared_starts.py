"""Probe: D-REX with every noise level started from the same reset states.

In a fit, noisy rollout k resets its env with its own seed, so two rollouts that a
pair compares start from different states. Where the start decides the return more
than the noise does (a maze with a random start and goal), the noise-ranked pairs
then say little about the true return. This probe refits a model with:

* ``--starts shared``: rollout k at every noise level resets with the seed of the
  k-th rollout of the first level (``seed + k % per_level``), so each level is rolled
  out from the same ``rollouts_per_level`` start states (held-out rollouts likewise,
  from their own ``eval_rollouts_per_level`` ones). The noise draws stay per rollout.
* ``--pairs same-start`` (with shared starts): a pair's two rollouts also share their
  start state, and its two snippets start at the same time step.

It changes no package code: the two functions are replaced for the one fit, in this
process. The fit's other knobs are those of ``--like`` (a model folder's
report.json) or the preset. Scoring is as for any model, e.g. on the saved oracle
episodes with ``fidelity_beyond_demos.py score``. The true reward is not read by
the fit, as in every fit:

    python benchmarks/shared_starts.py benchmarks/demos/pointmaze_umaze_dense.npz \\
        --like models/pointmaze_umaze_dense -o runs/shared_starts/pointmaze
    python benchmarks/shared_starts.py benchmarks/demos/pointmaze_umaze_dense.npz \\
        --like models/pointmaze_umaze_dense --pairs same-start -o runs/shared_starts/pointmaze_pairs
    python benchmarks/fidelity_beyond_demos.py score \\
        --env gymnasium_robotics:PointMaze_UMazeDense-v3 --demo-return 180.3 \\
        --demos benchmarks/demos/pointmaze_umaze_dense.npz --no-write \\
        models/pointmaze_umaze_dense runs/shared_starts/pointmaze runs/shared_starts/pointmaze_pairs
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np


class _SharedStartEnv:
    """Passes everything to ``env`` but resets rollout ``k`` at the seed of rollout
    ``k % per_level``: the caller resets it at ``base + k``."""

    def __init__(self, env, k: int, per_level: int) -> None:
        self._env, self._shift = env, k % per_level - k

    def reset(self, *, seed: int, **kw):
        return self._env.reset(seed=seed + self._shift, **kw)

    def __getattr__(self, name: str):
        return getattr(self._env, name)


@contextlib.contextmanager
def shared_starts(config, *, same_start_pairs: bool = False) -> Iterator[None]:
    """Within the block, fits roll every noise level out from the same start states
    (and, with ``same_start_pairs``, pair only rollouts that share one, at equal times).

    Example:
        >>> from gym_drex.fit.config import FitConfig
        >>> import gym_drex.fit.pipeline as pipeline
        >>> cfg = FitConfig(noise_levels=2, rollouts_per_level=2, eval_rollouts_per_level=1)
        >>> act = lambda o: np.zeros((len(o), 1), np.float32)
        >>> with shared_starts(cfg):
        ...     rs = pipeline.collect_rollouts("Pendulum-v1", act, [0.0, 0.0, 0.5, 0.5],
        ...         noise="gaussian", horizon=5, fixed_horizon=True, seed=0)
        >>> bool((rs[0].obs[0] == rs[2].obs[0]).all()), bool((rs[0].obs[0] == rs[1].obs[0]).all())
        (True, False)
    """
    import gym_drex.fit.pipeline as pipeline
    import gym_drex.fit.rollouts as rollouts
    from gym_drex.fit.preferences import Pairs

    if same_start_pairs and config.still_pose_level is not None:
        raise ValueError(
            "`same_start_pairs` needs `still_pose_level` None: the still-pose "
            f"rollouts have no start to share. Received {config.still_pose_level}"
        )

    per_level = {"now": config.rollouts_per_level}
    collect, sample = pipeline.collect_rollouts, pipeline.sample_pairs
    run_batch = rollouts._run_batch

    def collect_shared(env_id, act, levels, **kw):
        # The fit's two calls (noisy rollouts, then held-out ones) repeat each level
        # rollouts_per_level and eval_rollouts_per_level times.
        per_level["now"] = max(1, len(levels) // config.noise_levels)
        return collect(env_id, act, levels, **kw)

    def run_batch_shared(envs, act, levels, idx, *rest):
        wrapped = [_SharedStartEnv(e, k, per_level["now"]) for e, k in zip(envs, idx, strict=True)]
        return run_batch(wrapped, act, levels, idx, *rest)

    def sample_same_start(levels, lengths, *, n_pairs, snippet_length, margin, rng,
                          short="drop"):  # fmt: skip
        if short != "drop":
            raise ValueError("`same_start_pairs` compares snippets at equal times: it needs "
                             f"`short_rollouts` 'drop'. Received {short!r}")  # fmt: skip
        levels, lengths = np.asarray(levels, np.float64), np.asarray(lengths)
        start_of = np.arange(len(levels)) % config.rollouts_per_level
        usable = np.flatnonzero(lengths >= snippet_length)
        a, b = np.meshgrid(usable, usable, indexing="ij")
        diff = levels[b] - levels[a]
        ok = (diff > 0) & (diff >= margin - 1e-9) & (start_of[a] == start_of[b])
        cand_i, cand_j = a[ok], b[ok]
        if len(cand_i) == 0:
            raise ValueError(f"no same-start rollout pair is `noise_margin`={margin} apart")
        pick = rng.integers(0, len(cand_i), size=n_pairs)
        ri, rj = cand_i[pick], cand_j[pick]
        s = rng.integers(0, np.minimum(lengths[ri], lengths[rj]) - snippet_length + 1)
        return Pairs(ri, s, rj, s.copy())

    pipeline.collect_rollouts, rollouts._run_batch = collect_shared, run_batch_shared
    if same_start_pairs:
        pipeline.sample_pairs = sample_same_start
    try:
        yield
    finally:
        pipeline.collect_rollouts, rollouts._run_batch = collect, run_batch
        pipeline.sample_pairs = sample


def config_like(model_dir: str | None, preset: str, overrides: dict):
    """The FitConfig of ``model_dir``'s report.json (or ``preset``), with ``overrides``.

    Example:
        >>> config_like(None, "improved", {"seed": 3}).seed
        3
    """
    from gym_drex import FitConfig

    if model_dir is None:
        return FitConfig.preset(preset, **overrides)
    knobs = json.loads((Path(model_dir) / "report.json").read_text())["config"]
    return dataclasses.replace(FitConfig.from_dict(knobs), **overrides)


def refit_parser(doc: str) -> argparse.ArgumentParser:
    """The arguments every refitting probe takes: the demos, ``-o``, ``--like``,
    ``--preset``, ``--set KNOB=VALUE`` and ``--env``.

    Example:
        >>> refit_parser("probe").parse_args(["d.npz", "-o", "m", "--set", "seed=1"]).set
        ['seed=1']
    """
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("demos")
    p.add_argument("-o", "--out", required=True, help="model folder to write")
    p.add_argument("--like", default=None, help="take the knobs of this model folder")
    p.add_argument("--preset", choices=["improved", "drex"], default="improved")
    p.add_argument("--set", action="append", default=[], metavar="KNOB=VALUE")
    p.add_argument("--env", default=None, help="env id (default: the demos' own)")
    return p


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fit_variance import parse_set  # this folder's KNOB=VALUE parser

    p = refit_parser(__doc__)
    p.add_argument("--pairs", choices=["any", "same-start"], default="any")
    args = p.parse_args(argv)

    import torch

    from gym_drex import fit

    torch.set_num_threads(1)
    config = config_like(args.like, args.preset, parse_set(args.set))
    with shared_starts(config, same_start_pairs=args.pairs == "same-start"):
        res = fit(args.demos, env_id=args.env, config=config, out_dir=args.out, force=True)
    rep = res.report
    print(f"{args.out}: pairs {args.pairs}, val pair accuracy {rep['pair_accuracy']['val']:.3f}, "
          f"held-out r {rep['held_out']['pearson']:.3f} "
          f"(Spearman {rep['held_out']['spearman']:.3f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
