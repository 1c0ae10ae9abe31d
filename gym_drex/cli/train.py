"""``gym-drex train ID --timesteps N``: PPO on a learned reward, scored on the true one."""

from __future__ import annotations

import argparse
import json

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``train`` verb.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> build_parser().parse_args(["train", "DREX-HalfCheetah-v0"]).timesteps is None
        True
    """
    p = sub.add_parser(
        "train",
        help="train SB3 PPO on a learned reward and evaluate it on the true reward",
        description="ID is a DREX-* id, a model folder / .onnx file (with --env if the model "
        "names none), or a plain Gymnasium id (the oracle: PPO on the true reward). PPO runs "
        "the settings in the model card's train entry (SB3 defaults plus VecNormalize for "
        "envs that can end an episode on falling, the RL Zoo's tuned settings elsewhere; a "
        "plain env id gets the same rule); flags override them, and the record says what "
        "ran.",
    )
    p.add_argument("target", metavar="ID", help="DREX id, model folder, or Gymnasium id")
    p.add_argument("--env", default=None, help="base env of a model folder that names none")
    p.add_argument("--env-module", action="append", default=[], metavar="MODULE",
                   help="import MODULE first (registers custom envs); repeatable")  # fmt: skip
    p.add_argument("--env-kwargs", default=None, metavar="JSON", help="gym.make kwargs")
    p.add_argument("--timesteps", type=int, default=None,
                   help="PPO environment steps (default: the model card's, 1000000)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of PPO and the evaluation (default: 0)")
    p.add_argument("--eval-episodes", type=int, default=10,
                   help="true-reward episodes (default: 10)")
    p.add_argument("-o", "--out", default=None, help="write the JSON record here")
    p.add_argument(
        "--save-policy", default=None, metavar="ZIP",
        help="save the final PPO policy here (SB3 zip), the kept one (--ppo-tries) as "
        "<stem>.selected.zip, and their observation statistics as <stem>[.selected]"
        ".obs_norm.npz where PPO normalised them; gym_drex.bench.train.load_trained_policy "
        "reads them back",
    )  # fmt: skip
    p.add_argument(
        "--ppo", choices=("zoo", "sb3"), default=None,
        help="PPO settings: the RL Zoo's tuned ones for the env, or SB3 defaults + "
        "VecNormalize (default: the model card's; for a plain env id, sb3 where the env "
        "can end an episode on falling, else zoo: docs/method.md, \"PPO settings\")",
    )  # fmt: skip
    p.add_argument(
        "--ppo-tries", type=int, default=None, metavar="K",
        help="train K PPO runs (seeds seed, seed+1000, ...); each keeps the policy that "
        "scores best on the learned reward in checks during training, rescored on fresh "
        "starts, and the run with the best rescore is kept (no true reward is read to "
        "choose; gym_drex.bench.scoring states the constants). Default: the model card's (2 for a "
        "fit with --still-pose, else 1)",
    )  # fmt: skip
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="with --ppo-tries, run N of the runs at once, one process each")
    p.add_argument("--progress", action="store_true", help="show SB3's progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``gym-drex train``.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> run(build_parser().parse_args(["train", "Pendulum-v1", "--workers", "2"]))
        Traceback (most recent call last):
        ...
        ValueError: --workers 2 runs PPO runs side by side; it needs --ppo-tries 2 or more...
    """
    from gym_drex.cli.fit import import_env_modules, parse_env_kwargs

    import_env_modules(args.env_module)
    from gym_drex.fit import require_torch

    require_torch()
    from gym_drex.bench.train import resolve_target, train_defaults, train_policy

    target = resolve_target(args.target, env=args.env, env_kwargs=parse_env_kwargs(args.env_kwargs))
    tries = train_defaults(target)["ppo_tries"] if args.ppo_tries is None else args.ppo_tries
    if args.workers > 1 and tries == 1:
        given = "" if args.ppo_tries is not None else " (the model card's)"
        raise ValueError(f"--workers {args.workers} runs PPO runs side by side; it needs "
                         f"--ppo-tries 2 or more. Received --ppo-tries 1{given}")  # fmt: skip
    rec = train_policy(target, timesteps=args.timesteps, seed=args.seed,
                       eval_episodes=args.eval_episodes, out=args.out,
                       progress=args.progress, save_policy=args.save_policy, ppo=args.ppo,
                       ppo_tries=args.ppo_tries, workers=args.workers,
                       env_modules=args.env_module)  # fmt: skip
    ev = rec["eval"]
    learned = ev["learned_returns"]
    print(
        f"{rec['variant']} PPO on {rec['target']} ({rec['timesteps']} steps, "
        f"{rec['times_s']['train']:.0f} s{' summed over the runs' if 'ppo_tries' in rec else ''}"
        f", settings: {rec['ppo']['source']}; from {rec['train_settings']['from']})\n"
        f"true return over {ev['episodes']} episodes: {ev['true_mean']:.1f} +- {ev['true_std']:.1f}"
        + (f"; learned return {sum(learned) / len(learned):.1f}" if learned else "")
        + (_tries_line(rec) if "ppo_tries" in rec else "")
        + (_selected_line(rec) if "eval_selected" in rec else "")
        + "".join(f"\nsaved {path}" for path in rec.get("saved", {}).values())
        + (f"\nwrote {args.out}" if args.out else "")
    )
    if args.out is None:
        print(json.dumps({"true_returns": ev["true_returns"]}))
    return 0


def _tries_line(rec: dict) -> str:
    tries = rec["ppo_tries"]
    scores = ", ".join(f"seed {t['seed']}: {t['rescore']:.1f}" for t in tries["tried"])
    return (
        f"\nPPO runs tried (training-reward rescore of each kept policy): {scores}; "
        f"kept seed {tries['kept_seed']} (the returns above are its)"
    )


def _selected_line(rec: dict) -> str:
    sel, ev = rec["selection"], rec["eval_selected"]
    return (
        f"\nkept the policy of step {sel['best_step']} (training-reward return "
        f"{sel['best_mean']:.1f}; rescored on {sel['rescore']['episodes']} other starts: "
        f"{sel['rescore']['mean']:.1f}): true return {ev['true_mean']:.1f} +- "
        f"{ev['true_std']:.1f}"
    )
