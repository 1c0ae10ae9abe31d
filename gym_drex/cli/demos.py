"""``gym-drex demos``: record demonstrations into a demos.npz file.

Three sources, exactly one per call::

    gym-drex demos Hopper-v5 -o demos.npz --policy model.zip
    gym-drex demos Hopper-v5 -o demos.npz --train-timesteps 300000 --target-return 1000
    gym-drex demos --from-minari mujoco/hopper/medium-v0 -o demos.npz

The file follows the demos.npz schema (see :mod:`gym_drex.demos`) and keeps the true
rewards for reference only. Stable-Baselines3 and torch are imported only when a
policy is loaded or trained.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from pathlib import Path

import numpy as np

__all__ = ["add_parser", "run"]

_DTYPES = {"float32": np.float32, "float64": np.float64, "keep": None}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``demos`` verb to the ``gym-drex`` parser.

    Example:
        >>> import argparse
        >>> sub = argparse.ArgumentParser(prog="gym-drex").add_subparsers()
        >>> p = add_parser(sub)
        >>> args = p.parse_args(["Pendulum-v1", "-o", "d.npz", "--train-timesteps", "100"])
        >>> args.train_timesteps, args.episodes, args.func is run
        (100, None, True)
    """
    p = subparsers.add_parser(
        "demos",
        help="record demonstrations (from a policy, a weak PPO demonstrator, or Minari)",
        description="Record demonstrations into a demos.npz file: from a Stable-Baselines3 "
        "policy (--policy), from a deliberately weak PPO demonstrator trained here on the "
        "true reward (--train-timesteps), or from a local Minari dataset (--from-minari). "
        "True returns are stored for reference only.",
    )
    p.add_argument("env", nargs="?", metavar="ENV", help="Gymnasium id (module:EnvId works too)")
    p.add_argument("-o", "--output", required=True, help="the demos.npz file to write")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--policy",
        metavar="ZIP",
        help="a Stable-Baselines3 model zip to record (SB3's loader unpickles parts of "
        "it: use only zips you trust)",
    )
    src.add_argument(
        "--train-timesteps",
        type=int,
        metavar="N",
        help="train a PPO demonstrator for at most N steps, then record it",
    )
    src.add_argument(
        "--from-minari",
        metavar="PATH_OR_ID",
        help="convert a local Minari dataset (a folder, or an id in the local datasets dir)",
    )
    _add_training_options(p)
    p.add_argument(
        "--algo",
        default=None,
        help="with --policy: the SB3 algorithm (default: read from the zip)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        metavar="E",
        help="episodes to record (default 5; with --from-minari: all)",
    )
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    p.add_argument(
        "--stochastic", action="store_true", help="sample actions instead of the policy's mode"
    )
    p.add_argument(
        "--env-kwargs", default=None, metavar="JSON", help="keyword arguments for gym.make"
    )
    p.add_argument(
        "--env-module",
        action="append",
        default=[],
        metavar="MOD",
        help="import MOD first (it registers custom envs); repeatable",
    )
    p.add_argument(
        "--obs-dtype",
        choices=sorted(_DTYPES),
        default="keep",
        help="dtype of the stored observations (float32 halves the file; default keep)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    p.set_defaults(func=run)
    return p


def _add_training_options(p: argparse.ArgumentParser) -> None:
    """The options of ``--train-timesteps``: the weak PPO demonstrator trained here."""
    p.add_argument(
        "--target-return",
        type=float,
        metavar="R",
        help="with --train-timesteps: stop once a deterministic evaluation reaches R",
    )
    p.add_argument(
        "--eval-every", type=int, default=None, metavar="N",
        help="with --train-timesteps: steps between evaluations (default 10000)",
    )  # fmt: skip
    p.add_argument(
        "--eval-episodes", type=int, default=None, metavar="K",
        help="with --train-timesteps: episodes per evaluation (default 3)",
    )  # fmt: skip
    p.add_argument(
        "--ppo-kwargs",
        default=None,
        metavar="JSON",
        help="extra stable_baselines3.PPO arguments, e.g. '{\"n_steps\": 512}'",
    )
    p.add_argument(
        "--save-policy", metavar="ZIP", help="with --train-timesteps: keep the trained policy"
    )


def _check_free(path: str, flag: str, force: bool) -> None:
    if Path(path).exists() and not force:
        raise FileExistsError(f"`{flag}` {path!r} already exists; pass --force to overwrite it")


def run(args: argparse.Namespace) -> int:
    """Run ``gym-drex demos``; returns the exit status.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> run(build_parser().parse_args(["demos", "-o", "d.npz", "--policy", "p.zip"]))
        Traceback (most recent call last):
        ...
        ValueError: `ENV` is required with --policy and --train-timesteps
    """
    from gym_drex import sources as demonstrators

    if not args.quiet:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("gym-drex demos: %(message)s"))
        log = logging.getLogger("gym_drex.sources")
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    else:
        handler = None
    try:
        return _run(args, demonstrators)
    finally:
        if handler is not None:
            logging.getLogger("gym_drex.sources").removeHandler(handler)


def _check_args(args: argparse.Namespace) -> None:
    """Refuse option combinations that cannot work, before anything is trained or read."""
    if args.env is None and args.from_minari is None:
        raise ValueError("`ENV` is required with --policy and --train-timesteps")
    only_training = {"--save-policy": args.save_policy, "--target-return": args.target_return,
                     "--ppo-kwargs": args.ppo_kwargs, "--eval-every": args.eval_every,
                     "--eval-episodes": args.eval_episodes}  # fmt: skip
    for flag, value in only_training.items():
        if value is not None and args.train_timesteps is None:
            raise ValueError(f"`{flag}` only applies with --train-timesteps")
    if args.algo is not None and args.policy is None:
        raise ValueError("`--algo` only applies with --policy")
    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"`--episodes` should be at least 1. Received {args.episodes}")
    for flag, path in (("--output", args.output), ("--save-policy", args.save_policy)):
        if path and Path(path).is_dir():
            raise ValueError(f"`{flag}` should be a file to write. Received {path!r}, a folder")
    _check_free(args.output, "--output", args.force)
    if args.save_policy:
        _check_free(args.save_policy, "--save-policy", args.force)


def _run(args: argparse.Namespace, demonstrators) -> int:  # noqa: ANN001
    _check_args(args)
    from gym_drex.cli.fit import parse_json_object

    env_kwargs = parse_json_object(args.env_kwargs, "--env-kwargs")
    ppo_kwargs = parse_json_object(args.ppo_kwargs, "--ppo-kwargs")
    if ppo_kwargs:
        from gym_drex.bench.ppo_settings import check_ppo_overrides

        check_ppo_overrides(ppo_kwargs, "--ppo-kwargs")
    for module in args.env_module:
        importlib.import_module(module)
    if args.env is not None and args.from_minari is None:  # before any training
        import gymnasium as gym

        try:
            gym.make(args.env, **env_kwargs).close()
        except TypeError as e:  # a kwarg the env does not take
            raise ValueError(f"`--env-kwargs` {env_kwargs} should be keyword arguments "
                             f"{args.env} takes: {e}") from None  # fmt: skip
    obs_dtype = _DTYPES[args.obs_dtype]
    say = (lambda *_: None) if args.quiet else print

    demos = _demos(args, demonstrators, env_kwargs, ppo_kwargs, obs_dtype, say)
    demos.save(args.output)
    returns = demos.returns
    ret = (
        f", true return mean {returns.mean():.1f} (max {returns.max():.1f})"
        if returns is not None
        else ""
    )
    say(
        f"wrote {args.output}: {demos.env_id}, {demos.n_episodes} "
        f"episode{'s' if demos.n_episodes != 1 else ''}, "
        f"{demos.n_steps} steps{ret}"
    )
    return 0


def _demos(args: argparse.Namespace, demonstrators, env_kwargs: dict, ppo_kwargs: dict | None,
           obs_dtype, say):  # noqa: ANN001  # fmt: skip
    """The demonstrations from the source the options name: Minari, a policy, or training."""
    if args.from_minari is not None:
        return demonstrators.from_minari(
            args.from_minari, env_id=args.env, n_episodes=args.episodes, obs_dtype=obs_dtype
        )
    if args.policy is not None:
        policy = demonstrators.load_policy(args.policy, algo=args.algo)
    else:
        policy = demonstrators.train_demonstrator(
            args.env,
            timesteps=args.train_timesteps,
            seed=args.seed,
            target_return=args.target_return,
            env_kwargs=env_kwargs,
            eval_every=10_000 if args.eval_every is None else args.eval_every,
            eval_episodes=3 if args.eval_episodes is None else args.eval_episodes,
            ppo_kwargs=ppo_kwargs,
        )
        # The demonstrators module's log (shown unless --quiet) says how long it trained.
        if args.save_policy:
            demonstrators.save_policy(policy, args.save_policy)
            say(f"saved the demonstrator policy to {args.save_policy}")
    return demonstrators.record(
        args.env,
        policy,
        n_episodes=args.episodes or 5,
        seed=args.seed,
        deterministic=not args.stochastic,
        env_kwargs=env_kwargs,
        obs_dtype=obs_dtype,
    )
