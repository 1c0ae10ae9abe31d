"""``gym-drex fit demos.npz -o DIR``: learn a reward model from demonstrations.

The options are what a user chooses (:class:`~gym_drex.fit.config.FitConfig`'s user
fields); the method's constants come with ``--preset``, and the budget knobs
(noise levels, rollouts, pairs, epochs) are Python-only, for tests and quick runs.
Warnings are printed after the summary, one plain line each.
"""

from __future__ import annotations

import argparse
import importlib
import json
import shlex
import sys
import warnings
from typing import Any

from gym_drex.fit.config import NOISE_TYPES, OFFSET_RULES, PRESETS, FitConfig

_DEFAULT = FitConfig()  # the defaults the help states

__all__ = ["add_parser", "run", "config_from_args", "import_env_modules", "parse_env_kwargs",
           "parse_json_object"]  # fmt: skip


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``fit`` verb.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> args = build_parser().parse_args(["fit", "d.npz", "-o", "out", "--still-pose"])
        >>> args.still_pose, args.preset
        (True, 'improved')
    """
    p = sub.add_parser(
        "fit",
        help="learn a reward model from demonstrations (D-REX)",
        description="Clone the demonstrator, roll the clone out with more and more noise, "
        "rank the rollouts (less noise is better) and learn a reward from the ranking; "
        "writes model.onnx, card.json, report.json and report.png to -o DIR.",
    )
    p.add_argument("demos", help="demos.npz file (at least 100 transitions; see the README)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="model folder to write")
    p.add_argument(
        "--preset", choices=PRESETS, default="improved",
        help="improved (default): the source paper's recipe with the deviations that "
        "measured better (a linear tanh reward, OU noise, fixed-horizon rollouts); drex: "
        "baseline D-REX as its released code runs it (3 MLPs, epsilon-greedy noise)",
    )  # fmt: skip
    p.add_argument(
        "--noise", choices=NOISE_TYPES, default=None,
        help="how the clone's actions are perturbed: epsilon replaces an action by a random "
        "one, gaussian adds independent noise, ou adds noise correlated over about 7 steps "
        "(default: the preset's, ou for improved, epsilon for drex and for discrete actions)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=None,
                   help=f"seed of the whole fit; the same seed rebuilds the same model.onnx "
                   f"(default: {_DEFAULT.seed})")  # fmt: skip
    p.add_argument("--env", default=None, help="env id to roll out in (default: the demos')")
    p.add_argument(
        "--env-module", action="append", default=[], metavar="MODULE",
        help="import MODULE first, e.g. one that registers your envs (repeatable)",
    )  # fmt: skip
    p.add_argument(
        "--env-kwargs", default=None, metavar="JSON",
        help='extra gym.make arguments as JSON, e.g. \'{"ctrl_cost_weight": 0.1}\'',
    )  # fmt: skip
    p.add_argument(
        "--model-id", default=None, help="the id the model registers as (default: DREX-<Name>-v0)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing model folder, whole (never one holding the demos)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars and no summary")
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        metavar="N",
        help=f"steps per noisy rollout (default: {_DEFAULT.horizon})",
    )
    p.add_argument(
        "--offset", choices=OFFSET_RULES, default=None,
        help="the constant added to the reward, which sets what surviving a step is worth in "
        "an env that ends on a fall: absorbing (improved default) makes the states after a "
        "fall score 0, unless falling would then pay a poor policy (floor instead; also "
        "where no rollout falls); floor makes the reward >= 0, so surviving always pays "
        "(Ant ships with it); lifted is absorbing raised until a starting policy scores "
        "above 0 (the Hopper recipe)",
    )  # fmt: skip
    p.add_argument(
        "--still-pose", action="store_true",
        help="also rank the reset pose held still below the demonstrator's play (at noise "
        "level 0.8), so the reward pays less for standing: helps on Hopper, hurts on "
        "HalfCheetah",
    )  # fmt: skip
    p.add_argument(
        "--use-action",
        action="store_true",
        help="let the reward read the action too, R(s', a) instead of R(s')",
    )
    p.set_defaults(func=run)  # gym_drex.cli.main puts the flag map in args.cli_options


def config_from_args(args: argparse.Namespace) -> FitConfig:
    """The FitConfig of a parsed command line.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> a = build_parser().parse_args(["fit", "d.npz", "-o", "o", "--preset", "drex",
        ...                                "--horizon", "500", "--offset", "floor"])
        >>> c = config_from_args(a)
        >>> c.preset, c.horizon, c.offset, c.method.ensemble_size
        ('drex', 500, 'floor', 3)
    """
    given = {k: getattr(args, k) for k in ("seed", "horizon") if getattr(args, k) is not None}
    return FitConfig(preset=args.preset, noise=args.noise, offset=args.offset,
                     still_pose=args.still_pose, use_action=args.use_action, **given)  # fmt: skip


def import_env_modules(modules: list[str]) -> None:
    """Import each module (one that registers custom envs), with a clear error.

    Example:
        >>> import_env_modules(["json"])
    """
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise ImportError(f"`--env-module` {name!r} could not be imported: {e}") from e


def parse_env_kwargs(text: str | None) -> dict[str, Any]:
    """Parse ``--env-kwargs`` JSON into a dict.

    Example:
        >>> parse_env_kwargs('{"terminate_when_unhealthy": false}')
        {'terminate_when_unhealthy': False}
    """
    return parse_json_object(text, "--env-kwargs")


def parse_json_object(text: str | None, flag: str) -> dict[str, Any]:
    """Parse the JSON object given to the command-line flag ``flag`` ({} when not given).

    Example:
        >>> parse_json_object('{"gamma": 0.999}', "--ppo-kwargs"), parse_json_object(None, "-x")
        ({'gamma': 0.999}, {})
    """
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"`{flag}` should be a JSON object. Received {text!r} ({e})") from None
    if not isinstance(value, dict):
        raise ValueError(f"`{flag}` should be a JSON object. Received {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    """Run ``gym-drex fit``: the fit, then a summary and the fit's warnings.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> run(build_parser().parse_args(["fit", "nowhere.npz", "-o", "out"]))
        Traceback (most recent call last):
        ...
        FileNotFoundError: ...nowhere.npz...
    """
    import_env_modules(args.env_module)
    config = config_from_args(args)
    from gym_drex.fit import require_torch

    require_torch()
    from gym_drex.fit.pipeline import fit

    argv = getattr(args, "argv", None)
    command = None if argv is None else "gym-drex " + " ".join(shlex.quote(a) for a in argv)
    with warnings.catch_warnings(record=True) as caught:  # printed below, one line each
        result = fit(args.demos, env_id=args.env, env_kwargs=parse_env_kwargs(args.env_kwargs),
                     config=config, out_dir=args.out, force=args.force, model_id=args.model_id,
                     progress=not args.quiet, command=command)  # fmt: skip
    if not args.quiet:
        print(_summary(result.report))
        print(f"wrote {result.out_dir}")
    _print_warnings([str(w.message) for w in caught], getattr(args, "cli_options", {}))
    return 0


def _summary(r: dict[str, Any]) -> str:
    """The lines printed after a fit: times, pair accuracy, held-out correlation and
    what the reward pays for doing nothing."""

    def fmt(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.3f}"

    t, acc, ho = r["times_s"], r["pair_accuracy"], r["held_out"]
    lines = [
        f"fit {r['model_id']} on {r['env_id']} in {t['total']:.1f} s (bc {t['bc']:.1f}, "
        f"rollouts {t['rollouts']:.1f}, reward {t['reward']:.1f})",
        f"pair accuracy: train {fmt(acc['train'])}, validation {fmt(acc['val'])}",
        f"held-out correlation with the true return: pearson {fmt(ho['pearson'])}, "
        f"spearman {fmt(ho['spearman'])} ({ho['n_trajectories']} rollouts)",
    ]
    idle = r.get("idle")
    if idle is not None:
        ratio = "" if idle["ratio"] is None else f", {idle['ratio']:.2f}x the demos'"
        lines.append(
            f"doing nothing: the reset pose held scores {idle['reset_pose']:.3f} a step"
            f"{ratio} {idle['demos']:.3f}; zero actions {idle['zero_action']:.3f} "
            f"({idle['zero_action_steps']} steps)"
        )
    return "\n".join(lines)


def _print_warnings(messages: list[str], options: dict[str, str]) -> None:
    """Each warning as one plain line on stderr, in CLI words, without source lines."""
    from gym_drex.cli import cli_words

    for line in dict.fromkeys(" ".join(m.split()) for m in messages):  # each one once
        print(f"gym-drex fit: warning: {cli_words(line, options)}", file=sys.stderr)
