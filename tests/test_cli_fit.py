"""``gym-drex fit``: its options, its messages and its output, as a user meets them."""

import dataclasses
import json
import re
import subprocess
import sys

import pytest
from fit_helpers import TINY, pendulum_demos

import gym_drex.cli.fit as cli_fit
from gym_drex.cli import main

OPTIONS = ["-h", "-o", "--preset", "--noise", "--seed", "--env", "--env-module", "--env-kwargs",
           "--model-id", "--force", "--quiet", "--horizon", "--offset", "--still-pose",
           "--use-action"]  # fmt: skip


@pytest.fixture
def demos_file(tmp_path):
    path = tmp_path / "demos.npz"
    pendulum_demos().save(path)
    return path


@pytest.fixture
def tiny_budget(monkeypatch):
    """The CLI's config on the tests' tiny budget (the budget is not a CLI option)."""
    real = cli_fit.config_from_args
    monkeypatch.setattr(cli_fit, "config_from_args",
                        lambda args: dataclasses.replace(real(args), **TINY))  # fmt: skip


def test_help_lists_the_decided_options_only():
    proc = subprocess.run([sys.executable, "-m", "gym_drex", "fit", "--help"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0
    usage = proc.stdout.split("\n\n")[0]
    assert re.findall(r"\[(-[-\w]+)", usage) + re.findall(r" (-o) ", usage) == [
        o for o in OPTIONS if o != "-o"] + ["-o"]  # fmt: skip
    assert "experiment" not in proc.stdout and "session" not in proc.stdout


def test_the_options_become_the_config():
    args = ["fit", "d.npz", "-o", "o", "--preset", "drex", "--noise", "ou", "--seed", "3",
            "--horizon", "400", "--offset", "lifted", "--still-pose", "--use-action"]  # fmt: skip
    from gym_drex.cli import build_parser
    from gym_drex.fit.config import FitConfig

    got = cli_fit.config_from_args(build_parser().parse_args(args))
    assert got == FitConfig(preset="drex", noise="ou", seed=3, horizon=400, offset="lifted",
                            still_pose=True, use_action=True)  # fmt: skip
    plain = cli_fit.config_from_args(build_parser().parse_args(["fit", "d.npz", "-o", "o"]))
    assert plain == FitConfig()  # an option left out is the preset's


def test_misspelt_env_is_a_one_line_error(demos_file, tmp_path, capsys):
    assert main(["fit", str(demos_file), "-o", str(tmp_path / "o"), "--env", "Pendulm-v1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("gym-drex fit: error:") and "Pendulum" in err


def test_too_small_demos_are_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "small.npz"
    pendulum_demos(n_episodes=2, steps=10).save(path)
    assert main(["fit", str(path), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not (tmp_path / "o").exists()
    assert "small.npz holds 20 transitions (2 episodes); a fit needs at least 100" in err


def test_fit_end_to_end(demos_file, tmp_path, capsys, tiny_budget):
    """A custom env module, an explicit noise and seed: the summary, the card (with the
    command), and a rerun that names the option it needs."""
    out = tmp_path / "cli-model"
    args = ["fit", str(demos_file), "-o", str(out), "--env", "DrexTestNoisyPendulum-v0",
            "--env-module", "drex_test_envs", "--noise", "gaussian", "--seed", "2", "--quiet"]
    assert main(args[:-1]) == 0
    got = capsys.readouterr()
    assert "pair accuracy" in got.out and f"wrote {out}" in got.out
    assert "doing nothing: the reset pose held scores" in got.out
    card = json.loads((out / "card.json").read_text())
    assert card["fit_config"]["noise"] == "gaussian" and card["seed"] == 2
    assert card["env_id"] == "DrexTestNoisyPendulum-v0"
    assert card["command"].startswith("gym-drex fit ") and "--seed 2" in card["command"]
    assert main(args) == 1
    got = capsys.readouterr()
    assert got.out == "" and "already exists; pass --force to replace it" in got.err


def test_warnings_are_plain_lines_after_the_bars_and_the_summary(
    demos_file, tmp_path, capsys, tiny_budget, monkeypatch
):
    """A reward that pays for doing nothing ends the fit with one plain warning line, in
    CLI words, after the progress bars and the summary, with no source line."""
    import gym_drex.fit.card as card

    real = card._idle
    monkeypatch.setattr(card, "_idle", lambda *a: {**real(*a), "ratio": 1.25})
    assert main(["fit", str(demos_file), "-o", str(tmp_path / "o")]) == 0
    got = capsys.readouterr()
    assert "4/4 export and report" in got.err  # the bars were on
    tail = got.err[got.err.rindex("4/4 export and report"):].split("\n", 1)[1]
    lines = [x for x in tail.splitlines() if x.strip()]
    assert lines and all(x.startswith("gym-drex fit: warning: ") for x in lines)
    (idle,) = [x for x in lines if "1.25x" in x]
    # Pendulum cannot fall: the advice is another seed, not the still-pose prior
    assert "refit with another --seed" in idle and "still-pose" not in idle
    assert "`" in idle  # report.json `idle` stays
    assert "warnings.warn" not in got.err and "stacklevel" not in got.err
    assert got.out.rstrip().endswith(f"wrote {tmp_path / 'o'}")
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert any("1.25x" in w and "another `seed`" in w for w in report["warnings"])
