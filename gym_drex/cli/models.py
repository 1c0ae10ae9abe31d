"""``gym-drex models list | info | install | remove``: the reward model store.

Runtime-only: nothing here imports torch.
"""

from __future__ import annotations

import argparse
import json
import sys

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
    ls = sub.add_parser("list", help="id, env, source, correlation and size of every model")
    ls.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    info = sub.add_parser("info", help="print a model's card.json, its path, source and backend")
    info.add_argument("model_id", metavar="ID")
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
        entries = store.find_models()
        # Registration goes through the entries in this order, so the last entry of
        # an id is the one gym.make uses (a user model shadows a bundled one).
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
            }
            for e in entries
        ]
        if args.json:
            for row in rows:
                print(json.dumps(row), file=out)
            return 0
        if not rows:
            print(f"No models installed. User store: {store.user_models_dir()}", file=out)
            return 0
        table = [("ID", "ENV", "SOURCE", "CORR", "SIZE")] + [
            (
                r["id"],
                r["env"],
                r["source"] if r["active"] else f"{r['source']} (shadowed)",
                "-" if r["correlation"] is None else f"{r['correlation']:.3f}",
                _size(r["size"]),
            )
            for r in rows
        ]
        widths = [max(len(row[i]) for row in table) for i in range(5)]
        for row in table:
            print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip(),
                  file=out)
        return 0
    if args.action == "info":
        from gym_drex.reward_model import RewardModel

        entry = store.get_model(args.model_id)
        backend = RewardModel.load(entry.path).backend  # what gym.make will compute it with
        card = {"path": str(entry.path), "source": entry.source, "backend": backend,
                **entry.card}  # fmt: skip
        print(json.dumps(card, indent=2), file=out)
        return 0
    if args.action == "install":
        entry = store.install(args.source, env_id=args.env_id, model_id=args.model_id,
                              force=args.force)
        print(f"Installed {entry.id} (env {entry.env_id}) in {entry.path}", file=out)
        print(f'Use it with gym.make("gym_drex:{entry.id}")', file=out)
        return 0
    if args.action == "remove":
        path = store.remove(args.model_id)
        print(f"Removed {args.model_id} ({path})", file=out)
        return 0
    raise ValueError(f"`action` should be list, info, install or remove. Received {args.action!r}")
