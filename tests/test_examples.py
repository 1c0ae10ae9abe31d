"""Each script in examples/ runs, as a user runs it, with its default small budget.

The scripts run in a subprocess from a temporary working directory, with
``GYM_DREX_HOME`` pointed at an empty temporary store, so they can lean on nothing but
the package and its bundled models. Times are for the project's 2-core machine.
"""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import pytest
from script_runner import run_checkout_script

import gym_drex  # noqa: F401  (registers the bundled models)

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "examples"

needs_cheetah = pytest.mark.skipif(
    "DREX-HalfCheetah-v0" not in gym.registry,
    reason="the bundled model models/halfcheetah (DREX-HalfCheetah-v0) is not present",
)


def run_example(name: str, tmp_path, *args: str, timeout: float = 300) -> str:
    home = {"GYM_DREX_HOME": str(tmp_path / "drex-home")}  # an empty model store
    return run_checkout_script(EXAMPLES / name, *args, cwd=tmp_path, env=home, timeout=timeout)


def test_every_example_is_tested():
    tested = {"gymnasium_loop.py", "train_ppo_sb3.py", "fit_from_demos.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.py")))
def test_example_has_docstring_and_full_flag(name):
    text = (EXAMPLES / name).read_text()
    assert text.startswith('"""'), f"{name} should open with a docstring"
    assert "--full" in text and f"python examples/{name}" in text


@needs_cheetah
def test_gymnasium_loop(tmp_path):  # ~2 s
    out = run_example("gymnasium_loop.py", tmp_path, "--steps", "50")
    assert "single env, 50 steps" in out and "vector env, 4 sub-envs" in out
    for policy in ("still", "random"):
        assert re.search(rf"{policy}: learned return\s+-?\d", out)
        assert re.search(rf"{policy}: learned returns \[", out)


@needs_cheetah
@pytest.mark.expensive  # ~30 s: four SubprocVecEnv workers start, two PPO updates
def test_train_ppo_sb3(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = run_example("train_ppo_sb3.py", tmp_path)
    assert "trained 4096 steps" in out
    assert re.search(r"training episodes: mean learned return -?\d.*mean true return -?\d", out)
    assert re.search(r"eval episode 0: learned return\s+-?\d.*true return\s+-?\d", out)


@pytest.mark.expensive
def test_fit_from_demos(tmp_path):  # ~25 s: a tiny fit, then 2048 PPO steps
    pytest.importorskip("stable_baselines3")
    out = run_example("fit_from_demos.py", tmp_path)
    assert "installed DREX-MyHalfCheetah-v0" in out
    assert "gym.make('DREX-MyHalfCheetah-v0')" in out
    assert "PPO: 2048 steps on the learned reward" in out
    assert re.search(r"evaluation episode: learned return -?\d.*true return -?\d", out)
    # The example's throwaway store is gone; the test's store was never touched.
    assert not (tmp_path / "drex-home").exists()
