"""The ``gym-drex`` command line.

Each verb lives in :mod:`gym_drex.cli` as a module with ``add_parser(subparsers)``
and ``run(args) -> int``. Verb modules import nothing heavy at import time, so
``gym-drex --help`` and the runtime verbs (``models``) never load torch.

Example:
    >>> try:
    ...     main(["--version"])
    ... except SystemExit as e:  # argparse exits after printing the version
    ...     print("exit status", e.code)
    gym-drex ...
    exit status 0
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

_VERBS = ("fit", "demos", "train", "bench", "models")


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with one sub-parser per verb.

    Example:
        >>> parser = build_parser()
        >>> parser.prog
        'gym-drex'
    """
    from gym_drex import __version__

    parser = argparse.ArgumentParser(
        prog="gym-drex",
        description="Learn reward functions from demonstrations (D-REX) and serve them "
        "as Gymnasium environments.",
    )
    parser.add_argument("--version", action="version", version=f"gym-drex {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb in _VERBS:
        importlib.import_module(f"gym_drex.cli.{verb}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gym-drex``; returns the process exit status.

    Example:
        >>> main(["bench"])  # an error prints one line to stderr and returns 1
        1
    """
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.argv = argv  # the command line, recorded in what a verb writes (card.json)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("gym-drex: interrupted; nothing was written", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, ImportError, KeyError) as e:
        print(f"gym-drex {args.verb}: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:
        import gymnasium

        if not isinstance(e, gymnasium.error.Error):  # a bug: keep the traceback
            raise
        print(f"gym-drex {args.verb}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
