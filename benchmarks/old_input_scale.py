"""``gym-drex fit`` with the input standardisation as it was before 2026-12-17.

Until the twenty-first session, ``gym_drex.fit.bc.input_stats`` gave every
dimension the scale ``std + 1e-6``, also a dimension that does not move in the data,
which then reached the behaviour-cloned policy (and the reward net) as a jump of up
to a million standard deviations the first time it moved. This script swaps that
rule back in for one fit, so the Ant comparison in benchmarks/RESULTS.md ("Ant: a
refit after the standardisation fix") can be rerun; everything else is the current
code. The arguments are ``gym-drex``'s own::

    python benchmarks/old_input_scale.py fit benchmarks/demos/ant.npz \\
        -o runs/ant_refit/floor_oldstats --seed 0 --offset floor --force --quiet

Not for real use: it exists to measure what the fix changed.
"""

from __future__ import annotations

import sys

import numpy as np


def old_input_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The earlier rule: mean, and std + 1e-6 for every dimension."""
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    return x.mean(0), (x.std(0) + 1e-6).astype(x.dtype)


def main(argv: list[str]) -> int:
    import gym_drex.fit.bc as bc
    import gym_drex.fit.reward_net as reward_net
    from gym_drex.cli import main as cli_main

    bc.input_stats = old_input_stats  # the BC policy's standardisation
    reward_net.input_stats = old_input_stats  # the reward net's (imported by name there)
    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
