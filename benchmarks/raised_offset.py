"""Probe: where the absorbing offset's guard fires, raise the offset instead of
switching to the floor.

The improved preset's constant (``FitConfig.offset = "absorbing"``) makes the states
after a rollout's termination score 0 on average. A guard keeps it only if the
noisier half of the rollouts then scores above 0 a step before their termination;
otherwise ending an episode would pay a poor policy, and the fit switches to
``"floor"``: +1 for a tanh reward, most of which is then a bonus for surviving. The
switch is all or nothing: a fit whose noisier half scores -0.003 gets the same +1
as one at -0.5 (Walker2d's bundled fit: -0.139). This probe refits a model with a
continuous rule in its place: keep the absorbing constant and raise it just enough
that the noisier half scores ``margin`` (a fraction of the standard deviation of
its rewards before termination) a step before terminating. Fits whose guard does
not fire are unchanged, to the byte. ``--lift-start`` (also lift the constant until
the reset pose held and the zero-action rollout score that margin a step, never
above the floor) became the package's ``offset = "lifted"`` in the fifteenth
session (``gym-drex fit --offset lifted``); the flag now runs that rule, which
rebuilds the probe's models (benchmarks/RESULTS.md).

It changes no package code: ``pipeline._offset`` is wrapped for the one fit, in this
process, and ``pipeline._raw_reward`` is watched during each call to read the two
means the guard computed (the post-termination states', then the noisier half's
before termination). The fit's other knobs are those of ``--like`` (a model folder's
report.json) or the preset. The true reward is not read, as in every fit:

    python benchmarks/raised_offset.py benchmarks/demos/hopper.npz \\
        --like runs/hopper_still_select_sb3_fresh/models/Hopper-v5__improved__ou__seed5 \\
        -o runs/raised_offset/hopper_seed5
    gym-drex train runs/raised_offset/hopper_seed5 --seed 5 --ppo sb3 \\
        --select-every 50000 -o runs/raised_offset/hopper_seed5.json
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

RULE = "absorbing-raised"


@contextlib.contextmanager
def raised_offset(margin: float = 0.05) -> Iterator[list[dict]]:
    """Within the block, a fit whose absorbing offset the guard refuses keeps it,
    raised so that the noisier half of the rollouts scores ``margin`` standard
    deviations of its rewards a step before termination. Yields the list of offset
    decisions made in the block (the package's dicts, or the raised ones).

    Example:
        >>> with raised_offset(0.05) as decisions:  # doctest: +SKIP
        ...     fit("benchmarks/demos/hopper.npz", config=config, out_dir="runs/m")
    """
    from gym_drex.fit import pipeline

    if margin < 0:
        raise ValueError(f"`margin` should be >= 0. Received {margin}")
    offset, raw = pipeline._offset, pipeline._raw_reward
    decisions: list[dict] = []

    def watched_offset(reward, bank, output, rule, rollouts, **kw):
        means: list = []

        def watched_raw(reward_, bank_, mask):
            out = raw(reward_, bank_, mask)
            means.append(out)
            return out

        pipeline._raw_reward = watched_raw
        try:
            res = offset(reward, bank, output, rule, rollouts, **kw)
        finally:
            pipeline._raw_reward = raw
        guard_fired = (rule == "absorbing" and res["rule"] == "floor"
                       and "noisier_half_before_termination" in res)  # fmt: skip
        if guard_fired:
            after, before = means[0], means[1]  # the order in which _offset reads them
            lift = margin * float(before.std())
            res = {
                "rule": RULE,
                "value": -float(before.mean()) + lift,
                "absorbing": -float(after.mean()),
                "noisier_half_before_termination": lift,
                "guard": res["noisier_half_before_termination"],
                "margin": margin,
            }
        decisions.append(res)
        return res

    pipeline._offset = watched_offset
    try:
        yield decisions
    finally:
        pipeline._offset = offset


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fit_variance import parse_set  # this folder's KNOB=VALUE parser
    from shared_starts import config_like, refit_parser

    p = refit_parser(__doc__)
    p.add_argument("--margin", type=float, default=0.05,
                   help="what the noisier half scores before termination, in standard "
                        "deviations of its rewards there (default 0.05)")  # fmt: skip
    p.add_argument("--lift-start", action="store_true",
                   help="run the package's offset 'lifted' instead (gym-drex fit --offset "
                        "lifted; its margin is the package's 0.05)")  # fmt: skip
    args = p.parse_args(argv)

    import dataclasses

    import torch

    from gym_drex import fit

    torch.set_num_threads(1)
    config = config_like(args.like, args.preset, parse_set(args.set))
    if args.lift_start:
        if args.margin != 0.05:
            p.error("--margin is the package's 0.05 with --lift-start")
        config = dataclasses.replace(config, offset="lifted")
        res = fit(args.demos, env_id=args.env, config=config, out_dir=args.out, force=True)
        decision = res.report["offset"]
    else:
        with raised_offset(args.margin) as decisions:
            res = fit(args.demos, env_id=args.env, config=config, out_dir=args.out, force=True)
        decision = decisions[-1]
    rep = res.report
    idle = rep.get("idle") or {}
    print(f"{args.out}: offset {decision}, idle ratio {idle.get('ratio')}, "
          f"held-out r {rep['held_out']['pearson']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
