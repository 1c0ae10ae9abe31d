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
import re
import sys
import warnings

__all__ = ["main", "build_parser", "cli_words"]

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
    if not getattr(args, "cli_options", None):  # for verbs that print library messages
        args.cli_options = _options(parser, argv)
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warnings(args.verb, args.cli_options)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("gym-drex: interrupted; nothing was written", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, ImportError, KeyError) as e:
        print(f"gym-drex {args.verb}: error: {_message(e, parser, argv)}", file=sys.stderr)
        return 1
    except Exception as e:
        import gymnasium

        if not isinstance(e, gymnasium.error.Error):  # a bug: keep the traceback
            raise
        print(f"gym-drex {args.verb}: error: {_message(e, parser, argv)}", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = shown


def _one_line_warnings(verb: str, options: dict[str, str]):
    """A ``warnings.showwarning`` that prints each distinct warning once, as one plain
    line in CLI words, without the source line Python adds (MuJoCo repeats its
    notices for every env a run makes)."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
        text = cli_words(str(message), options)
        if text not in seen:
            seen.add(text)
            print(f"gym-drex {verb}: warning: {text}", file=sys.stderr)

    return show


# Python argument names whose CLI option has another name (`out_dir` is `-o/--out`).
_ALIASES = {"out_dir": "out", "env_id": "env", "path": "out"}


def _options(parser: argparse.ArgumentParser, argv: list[str]) -> dict[str, str]:
    """dest -> the long option of the (sub)parser that parsed ``argv``."""
    words = [a for a in argv if not a.startswith("-")]
    while True:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        nxt = next((subs[0].choices[w] for w in words if subs and w in subs[0].choices), None)
        if nxt is None:
            break
        words = words[words.index(next(w for w in words if subs[0].choices.get(w) is nxt)) + 1:]
        parser = nxt
    out = {}
    for action in parser._actions:
        longs = [o for o in action.option_strings if o.startswith("--")]
        if longs and action.dest != "help":
            out[action.dest] = longs[0]
    return out


def cli_words(message: str, options: dict[str, str]) -> str:
    """Say a library message in CLI words: `` `name` `` becomes ``--flag`` and
    ``name=True`` becomes ``--flag``, for the names the verb has an option for.

    The library speaks Python (its callers may be scripts); the CLI rewrites, so that no
    message mixes the two.

    Example:
        >>> cli_words("`out_dir` 'm' exists; pass force=True to replace it",
        ...           {"out": "--out", "force": "--force"})
        "--out 'm' exists; pass --force to replace it"
        >>> cli_words("`noise` 'ou' needs a Box; use noise='epsilon'", {"noise": "--noise"})
        "--noise 'ou' needs a Box; use --noise epsilon"
    """

    def flag(name: str) -> str | None:
        return options.get(name) or options.get(_ALIASES.get(name, ""))

    def sub(m: re.Match) -> str:
        name, value = m.group("name"), m.group("value")
        f = flag(name)
        if f is None:
            return m.group(0)
        if value is None:
            return f
        if value == "True":
            return f
        return f"{f} {value.strip(chr(39) + chr(34))}"

    pattern = r"`?(?<![\w-])(?P<name>[a-z_][a-z0-9_]*)(?:=(?P<value>'[^']*'|\"[^\"]*\"|[\w.-]+))?`?"
    return re.sub(pattern, lambda m: sub(m) if m.group(0).startswith("`") or m.group("value")
                  else m.group(0), message)


def _message(error: BaseException, parser: argparse.ArgumentParser, argv: list[str]) -> str:
    text = str(error.args[0]) if isinstance(error, KeyError) and error.args else str(error)
    return cli_words(text, _options(parser, argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
