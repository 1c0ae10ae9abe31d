"""``gym-drex fit demos.npz -o DIR``: learn a reward model from demonstrations.

One ``--option`` per :class:`~gym_drex.fit.config.FitConfig` field, generated
from the dataclass so the two never drift apart; an option left out keeps the
preset's value.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import shlex
import types
import typing
from typing import Any

from gym_drex.fit.config import NOISE_TYPES, PRESETS, FitConfig

__all__ = ["add_parser", "run", "config_from_args", "import_env_modules", "parse_env_kwargs"]

_EXPLICIT = ("seed", "noise")  # given their own short help below


def _field_type(f: dataclasses.Field) -> Any:
    hints = typing.get_type_hints(FitConfig)
    return hints[f.name]


def _converter(name: str, tp: Any):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is tuple:

        def parse_tuple(text: str) -> tuple[int, ...]:
            try:
                return tuple(int(x) for x in text.replace(" ", "").split(",") if x)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"`--{name}` should be comma-separated integers like 256,256. Received {text!r}"
                ) from None

        return parse_tuple
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = next(a for a in args if a is not type(None))

        def parse_optional(text: str):
            if text.lower() in ("none", "off"):
                return None
            try:
                return inner(text)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"`--{name}` should be {inner.__name__} or none. Received {text!r}"
                ) from None

        return parse_optional
    if origin is typing.Literal:
        return str
    return tp


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``fit`` verb.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> args = build_parser().parse_args(["fit", "d.npz", "-o", "out", "--eta", "0.2"])
        >>> args.eta, args.preset
        (0.2, 'improved')
    """
    p = sub.add_parser(
        "fit",
        help="learn a reward model from demonstrations (D-REX)",
        description="Behaviour cloning, noise injection, automatic ranking and reward "
        "learning; writes model.onnx, card.json, report.json and report.png to -o DIR.",
    )
    p.add_argument("demos", help="demos.npz file (see the README for the schema)")
    p.add_argument("-o", "--out", required=True, help="output model folder")
    p.add_argument("--preset", choices=PRESETS, default="improved",
                   help="improved (source paper) or drex (baseline D-REX)")  # fmt: skip
    p.add_argument(
        "--noise", choices=NOISE_TYPES, default=None,
        help="noise type (default: the preset's; ou for improved, epsilon for drex and for "
        "discrete actions)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=None, help="seed (default: 0)")
    p.add_argument("--env", default=None, help="env id to roll out in (default: the demos' env_id)")
    p.add_argument(
        "--env-module", action="append", default=[], metavar="MODULE",
        help="import MODULE first, e.g. one that registers your envs (repeatable)",
    )  # fmt: skip
    p.add_argument(
        "--env-kwargs", default=None, metavar="JSON",
        help='extra gym.make kwargs as JSON, e.g. \'{"ctrl_cost_weight": 0.1}\'',
    )  # fmt: skip
    p.add_argument("--model-id", default=None, help="registered id (default: DREX-<Name>-v0)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing model folder (whole; not one holding the demos)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    knobs = p.add_argument_group("knobs (default: the preset's value; improved shown)")
    for f in dataclasses.fields(FitConfig):
        if f.name in _EXPLICIT:
            continue
        flag = "--" + f.name.replace("_", "-")
        tp = _field_type(f)
        shown = f.default if not isinstance(f.default, tuple) else ",".join(map(str, f.default))
        if f.default == ():
            shown = '"" (no hidden layer)'
        text = f"{f.metadata['help']} [improved: {shown}]"
        if tp is bool:
            knobs.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                               help=text)  # fmt: skip
        else:
            choices = list(typing.get_args(tp)) if typing.get_origin(tp) is typing.Literal else None
            knobs.add_argument(flag, type=_converter(flag[2:], tp), default=None, choices=choices,
                               metavar=None if choices else f.name.upper(),
                               help=text)  # fmt: skip
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> FitConfig:
    """The FitConfig of a parsed command line: the preset, then every option given.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> a = build_parser().parse_args(["fit", "d.npz", "-o", "o", "--preset", "drex",
        ...                                "--reward-hidden", "64,64", "--no-fixed-horizon"])
        >>> c = config_from_args(a)
        >>> c.ensemble_size, c.reward_hidden, c.fixed_horizon
        (3, (64, 64), False)
    """
    overrides = {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(FitConfig)
        if getattr(args, f.name, None) is not None
    }
    return FitConfig.preset(args.preset, **overrides)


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
    """Run ``gym-drex fit``.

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
    result = fit(
        args.demos,
        env_id=args.env,
        env_kwargs=parse_env_kwargs(args.env_kwargs),
        config=config,
        out_dir=args.out,
        force=args.force,
        model_id=args.model_id,
        progress=not args.quiet,
        command=command,
    )
    if not args.quiet:
        r = result.report
        acc = r["pair_accuracy"]
        ho = r["held_out"]

        def fmt(x: float | None) -> str:
            return "n/a" if x is None else f"{x:.3f}"

        print(
            f"fit {r['model_id']} on {r['env_id']} in {r['times_s']['total']:.1f} s "
            f"(bc {r['times_s']['bc']:.1f}, rollouts {r['times_s']['rollouts']:.1f}, "
            f"reward {r['times_s']['reward']:.1f})\n"
            f"pair accuracy: train {fmt(acc['train'])}, validation {fmt(acc['val'])}\n"
            f"held-out correlation with the true return: pearson {fmt(ho['pearson'])}, "
            f"spearman {fmt(ho['spearman'])} ({ho['n_trajectories']} rollouts)"
        )
        idle = r.get("idle")
        if idle is not None:
            ratio = "" if idle["ratio"] is None else f", {idle['ratio']:.2f}x the demos'"
            print(
                f"doing nothing: the reset pose held scores {idle['reset_pose']:.3f} a step"
                f"{ratio} {idle['demos']:.3f}; zero actions {idle['zero_action']:.3f} "
                f"({idle['zero_action_steps']} steps)"
            )
        tries = r.get("tries")
        if tries is not None:
            tried = ", ".join(  # two decimals, as the "doing nothing" ratio above
                f"seed {t['seed']}: " + ("n/a" if t["idle_ratio"] is None
                                         else f"{t['idle_ratio']:.2f}x")
                for t in tries["tried"])  # fmt: skip
            print(f"fits tried (idle ratio): {tried}; kept seed {tries['kept_seed']}")
        print(f"wrote {result.out_dir}")
    return 0
