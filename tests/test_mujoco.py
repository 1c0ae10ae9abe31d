"""Tests of gym_drex/fit/_mujoco.py: MuJoCo's C warnings routed to Python."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import pytest

from gym_drex.fit._mujoco import MujocoWarning, mujoco_warnings_once

# mujoco 4 warns about HalfCheetah's XML (`settotalmass`) each time the model is compiled.
pytestmark = pytest.mark.skipif(
    int(mujoco.__version__.split(".")[0]) < 4, reason="needs a MuJoCo that warns on this XML"
)


def _make_cheetahs(n: int) -> None:
    for _ in range(n):
        gym.make("HalfCheetah-v5").close()


def test_warnings_become_python_warnings_shown_once(capfd):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("default")
        with mujoco_warnings_once():
            _make_cheetahs(3)
    assert [w.category for w in seen] == [MujocoWarning]
    assert "settotalmass" in str(seen[0].message)
    assert "settotalmass" not in capfd.readouterr().err  # nothing printed by MuJoCo itself
    assert mujoco.get_mju_user_warning() is None  # restored


def test_warnings_as_errors_do_not_cross_into_c(capfd):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with mujoco_warnings_once():
            _make_cheetahs(1)
    assert "MuJoCo warning: compiler attribute 'settotalmass'" in capfd.readouterr().err


def test_someone_elses_handler_is_left_alone():
    mine: list[str] = []
    mujoco.set_mju_user_warning(mine.append)
    try:
        with mujoco_warnings_once():
            _make_cheetahs(1)
        assert mujoco.get_mju_user_warning() is not None and len(mine) == 1
    finally:
        mujoco.set_mju_user_warning(None)


def test_bench_reads_its_grid_with_the_handler_on(monkeypatch, tmp_path):
    """`gym-drex bench` makes a grid's envs in the parent process (to check its action
    spaces): that happens with the handler installed, for a run and for --report."""
    import gym_drex.bench.grid as bench
    import gym_drex.bench.report as bench_report
    from gym_drex.cli import main

    seen: list[bool] = []

    def load_grid(path):
        seen.append(mujoco.get_mju_user_warning() is not None)
        raise ValueError("stop here: the grid itself is not the point")

    def write_report(paths, out_dir=None, *, grids=None):
        seen.append(mujoco.get_mju_user_warning() is not None)
        return tmp_path / "report.md"

    monkeypatch.setattr(bench, "load_grid", load_grid)
    monkeypatch.setattr(bench_report, "write_report", write_report)
    assert main(["bench", str(tmp_path / "g.toml")]) != 0  # load_grid's ValueError
    assert main(["bench", "--report", str(tmp_path / "r.jsonl")]) == 0
    assert seen == [True, True]
    assert mujoco.get_mju_user_warning() is None  # restored
