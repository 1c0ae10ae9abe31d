"""Tests for gym_drex.cli: the verbs, and how main() turns errors into exit statuses."""

import argparse
import re
import shlex

import gymnasium as gym
import pytest
from script_runner import REPO_ROOT

from gym_drex import __version__, cli


def test_every_verb_is_registered():
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert tuple(sub.choices) == cli._VERBS == ("fit", "demos", "train", "bench", "models")


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"gym-drex {__version__}"


def test_no_verb_prints_help_and_returns_2(capsys):
    assert cli.main([]) == 2
    assert "usage: gym-drex" in capsys.readouterr().out


def _parser_with(**verbs):
    """A build_parser stand-in whose verbs run the given functions."""

    def build():
        parser = argparse.ArgumentParser(prog="gym-drex")
        sub = parser.add_subparsers(dest="verb")
        for name, func in verbs.items():
            sub.add_parser(name).set_defaults(func=func)
        return parser

    return build


def _raising(exc):
    def run(args):
        raise exc

    return run


@pytest.mark.parametrize(
    "exc, status, err",
    [
        (KeyboardInterrupt(), 130, "gym-drex: interrupted; nothing was written"),
        (ValueError("`x` should be 1. Received 2"), 1, "gym-drex boom: error: `x` should be 1"),
        (FileExistsError("out exists"), 1, "gym-drex boom: error: out exists"),
        (gym.error.NameNotFound("Environment `Nope` doesn't exist."), 1,
         "gym-drex boom: error: Environment `Nope` doesn't exist."),
    ],
)  # fmt: skip
def test_user_errors_are_one_line_with_a_status(monkeypatch, capsys, exc, status, err):
    monkeypatch.setattr(cli, "build_parser", _parser_with(boom=_raising(exc)))
    assert cli.main(["boom"]) == status
    captured = capsys.readouterr().err
    assert captured.startswith(err) and captured.count("\n") == 1


def test_a_bug_keeps_its_traceback(monkeypatch):
    monkeypatch.setattr(cli, "build_parser", _parser_with(boom=_raising(RuntimeError("a bug"))))
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["boom"])


def test_verbs_return_their_status(monkeypatch):
    build = _parser_with(ok=lambda args: None, three=lambda args: 3)
    monkeypatch.setattr(cli, "build_parser", build)
    assert cli.main(["ok"]) == 0 and cli.main(["three"]) == 3


def _readme_commands():
    """Every ``gym-drex ...`` command in the README's bash blocks, continuations joined."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("#", 1)[0].split("&&"):
                words = shlex.split(part)
                if words[:1] == ["gym-drex"]:
                    commands.append(words[1:])
    return commands


def test_the_readmes_commands_parse():
    """A flag renamed or dropped must not leave the README's commands behind."""
    commands = _readme_commands()
    assert len(commands) >= 6  # the quickstart's fit and the worked example's steps
    parser = cli.build_parser()
    for argv in commands:
        args = parser.parse_args(argv)  # argparse exits on an unknown flag or a bad value
        assert args.func is not None, argv


def test_warnings_are_one_plain_line_each(monkeypatch, capsys):
    import argparse
    import warnings

    from gym_drex import cli

    def noisy(args: argparse.Namespace) -> int:
        for _ in range(3):
            warnings.warn("`out_dir` is odd; pass force=True", UserWarning, stacklevel=1)
        return 0

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser.parse_args(["models", "list"])  # the verb's parser, whose func is replaced
    sub = parser._subparsers._group_actions[0].choices["models"]
    sub._subparsers._group_actions[0].choices["list"].set_defaults(func=noisy)
    assert cli.main(["models", "list"]) == 0
    err = capsys.readouterr().err
    assert err == "gym-drex models: warning: `out_dir` is odd; pass force=True\n"
