"""``gym-drex models list | info | install | remove``: the reward model store.

Runtime-only: nothing here imports torch.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``models`` verb and its sub-commands.

    Example:
        >>> import argparse
        >>> top = argparse.ArgumentParser(prog="gym-drex")
        >>> p = add_parser(top.add_subparsers(dest="verb"))
        >>> top.parse_args(["models", "remove", "DREX-X-v0"]).model_id
        'DREX-X-v0'
    """
    p = subparsers.add_parser(
        "models",
        help="list, show, install or remove reward models",
        description="The reward model store: bundled models and the ones you install "
        "(in $GYM_DREX_HOME/models). Each registers a DREX-<Env>-v<k> id on `import gym_drex`.",
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    ls = sub.add_parser("list", help="id, env, source, correlation and size of every model, "
                        "and what a model's env needs that is not installed")
    ls.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    info = sub.add_parser("info", help="a short summary of a model: its env, what it was fit "
                          "from, its metrics, its files")
    info.add_argument("model_id", metavar="ID")
    info.add_argument("--json", action="store_true", help="print the model's card.json instead")
    inst = sub.add_parser(
        "install",
        help="verify a model and copy it into the user store",
        description="Install a model folder, a .zip/.tar.gz of one, or a bare .onnx file "
        "(with --env). Checks the sha256 in card.json, that the model loads and that its "
        "spaces match its env before copying anything.",
    )
    inst.add_argument("source", metavar="SOURCE", help="folder, .zip, .tar.gz or .onnx")
    inst.add_argument("--env", dest="env_id", default=None,
                      help="base Gymnasium env of a bare .onnx file")
    inst.add_argument("--id", dest="model_id", default=None,
                      help="install under this id (default: the card's; for a bare .onnx "
                      "file, DREX-<Env>-v0)")
    inst.add_argument("--force", action="store_true", help="replace a model with the same id")
    rm = sub.add_parser("remove", help="delete a user-installed model")
    rm.add_argument("model_id", metavar="ID")
    p.set_defaults(func=run)
    return p


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def run(args: argparse.Namespace) -> int:
    """Run ``gym-drex models ACTION``; returns the exit status.

    Example:
        >>> import os, tempfile
        >>> os.environ["GYM_DREX_HOME"] = tempfile.mkdtemp()
        >>> import contextlib, io
        >>> with contextlib.redirect_stdout(io.StringIO()) as out:
        ...     code = run(argparse.Namespace(action="list", json=True))
        >>> code, '"source": "bundled"' in out.getvalue()
        (0, True)
        >>> del os.environ["GYM_DREX_HOME"]
    """
    from gym_drex import store

    out = sys.stdout
    if args.action == "list":
        _list(store.find_models(), args.json, out)
        return 0
    if args.action == "info":
        entry = store.get_model(args.model_id)
        if args.json:
            print(json.dumps(entry.card, indent=2), file=out)
            return 0
        from gym_drex.reward_model import RewardModel

        backend = RewardModel.load(entry.path).backend  # what gym.make will compute it with
        print("\n".join(summary(entry, backend)), file=out)
        return 0
    if args.action == "install":
        entry = store.install(args.source, env_id=args.env_id, model_id=args.model_id,
                              force=args.force)  # fmt: skip
        print(f"Installed {entry.id} (env {entry.env_id}) in {entry.path}", file=out)
        print(f'Use it with gym.make("gym_drex:{entry.id}")', file=out)
        return 0
    if args.action == "remove":
        path = store.remove(args.model_id)
        print(f"Removed {args.model_id} ({path})", file=out)
        return 0
    raise ValueError(f"`action` should be list, info, install or remove. Received {args.action!r}")


def _list(entries: list, as_json: bool, out: Any) -> None:
    """The table (or JSON lines) of ``gym-drex models list``."""
    from gym_drex import store
    from gym_drex._base_env import needs

    # Registration goes through the entries in this order, so the last entry of an id
    # is the one gym.make uses (a user model shadows a bundled one).
    active = {e.id: e.path for e in entries}
    rows = [
        {
            "id": e.id,
            "env": e.env_id,
            "source": e.source,
            "correlation": e.correlation,
            "size": e.size,
            "path": str(e.path),
            "active": active[e.id] == e.path,
            "needs": needs(e.env_id),
        }
        for e in entries
    ]
    if as_json:
        for row in rows:
            print(json.dumps(row), file=out)
        return
    if not rows:
        print(f"No models installed. User store: {store.user_models_dir()}", file=out)
        return
    header = ("ID", "ENV", "SOURCE", "CORR", "SIZE")
    any_needs = any(r["needs"] for r in rows)  # the column only when a model needs something
    table = [header + (("NEEDS",) if any_needs else ())] + [
        (
            r["id"],
            r["env"],
            r["source"] if r["active"] else f"{r['source']} (shadowed)",
            "-" if r["correlation"] is None else f"{r['correlation']:.3f}",
            _size(r["size"]),
        )
        + ((r["needs"] or "",) if any_needs else ())
        for r in rows
    ]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    for row in table:
        cells = [c.ljust(w) for c, w in zip(row, widths, strict=False)] + list(row[len(widths):])
        print("  ".join(cells).rstrip(), file=out)


def _fit_from(card: dict[str, Any]) -> str:
    """What a model was fit from: the demos file and their episodes, as far as the card says."""
    demos = card.get("demos")
    if isinstance(demos, dict):
        demos = demos.get("path")
    if not isinstance(demos, str):
        words = shlex.split(card["command"]) if isinstance(card.get("command"), str) else []
        demos = words[2] if len(words) > 2 and words[1] == "fit" else None
    returns = (card.get("metrics") or {}).get("demo_returns")
    parts = [demos or "demos not recorded"]
    if isinstance(returns, list) and returns:
        n = len(returns)
        parts.append(f"{n} episode{'s' if n != 1 else ''}, mean return {sum(returns) / n:.1f}")
    if card.get("seed") is not None:
        parts.append(f"seed {card['seed']}")
    return ", ".join(parts)


def _metrics(card: dict[str, Any]) -> str | None:
    m = card.get("metrics") or {}
    shown = [(k.replace("_", " "), m[k]) for k in ("pearson", "spearman", "pair_accuracy")
             if isinstance(m.get(k), (int, float))]  # fmt: skip
    return ", ".join(f"{name} {v:.3f}" for name, v in shown) or None


def _train_line(model_id: str, train: Any) -> str | None:
    """The ``gym-drex train`` command the card's PPO settings give, if it has them."""
    if not isinstance(train, dict) or not isinstance(train.get("ppo"), str):
        return None
    tries = train.get("ppo_tries", 1)
    flags = f"--ppo {train['ppo']}" + (f" --ppo-tries {tries}" if tries != 1 else "")
    return f"  train:      gym-drex train {model_id} (runs {flags}, {train.get('timesteps')} steps)"


def summary(entry: Any, backend: str | None = None) -> list[str]:
    """The lines ``gym-drex models info ID`` prints: a summary for people.

    Args:
        entry: a :class:`gym_drex.store.ModelEntry`.
        backend: what computes its rewards (:attr:`gym_drex.RewardModel.backend`), if known.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex import store
        >>> from gym_drex.testing import write_model_folder
        >>> folder = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "m")
        >>> entry = store._read_entry(folder, "user")
        >>> for line in summary(entry, "numpy")[:3]:
        ...     print(line)
        DREX-HalfCheetah-v0 (user model): a learned reward for HalfCheetah-v5
          fit from:   demos not recorded, 1 episode, mean return 1.0, seed 0
          held out:   pearson 0.800, spearman 0.750, pair accuracy 0.900
    """
    from gym_drex._base_env import needs

    card = entry.card
    fit = card.get("fit_config") or {}
    how = [f"{k} {fit[k]}" for k in ("preset", "noise") if isinstance(fit.get(k), str)]
    if isinstance(card.get("reward_offset_rule"), str):
        how.append(f"offset {card['reward_offset_rule']}")
    reward = "R(s', a)" if card.get("uses_action") else "R(s')"
    files = ", ".join(f"{p.name} ({_size(p.stat().st_size)})"
                      for p in sorted(entry.path.iterdir()) if p.is_file())  # fmt: skip
    lines = [
        f"{entry.id} ({entry.source} model): a learned reward for {entry.env_id}",
        f"  fit from:   {_fit_from(card)}",
        f"  held out:   {_metrics(card) or 'no metrics recorded'}",
        f"  method:     {', '.join(how)}" if how else None,
        f"  reward:     {reward}" + (f", computed by {backend}" if backend else ""),
        f"  env kwargs: {json.dumps(entry.env_kwargs)}" if entry.env_kwargs else None,
        f"  fit time:   {card['fit_time_s']} s, gym-drex {card.get('gym_drex_version', '?')}"
        if card.get("fit_time_s") is not None else None,
        f"  command:    {card['command']}" if card.get("command") else None,
        f"  folder:     {entry.path}",
        f"  files:      {files}",
        f"  needs:      {needs(entry.env_id) or 'nothing to install'}",
        f'  use:        gym.make("gym_drex:{entry.id}")',
        _train_line(entry.id, card.get("train")),
        f"  the card:   gym-drex models info {entry.id} --json",
    ]
    return [line for line in lines if line is not None]
