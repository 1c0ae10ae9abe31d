"""Tests of the benchmark grid (gym_drex/bench/grid.py), its report
(gym_drex/bench/report.py) and the ``gym-drex bench`` verb."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from gym_drex.cli import main
from gym_drex.bench.grid import Cell, Grid, done_cells, load_grid, read_results, run_grid
from gym_drex.bench.report import PAPER_TABLE2, write_report
from gym_drex.fit.config import FIT_SEED_STRIDE

pytest.importorskip("torch")

REPO_ROOT = Path(__file__).resolve().parents[1]
GRIDS = REPO_ROOT / "benchmarks" / "grids"
TINY = GRIDS / "tiny.toml"
DEMOS = REPO_ROOT / "tests" / "data" / "pendulum_demos.npz"


# --------------------------------------------------------------------------- grid files
def test_committed_grids_load():
    tiny, t2, t3 = (load_grid(GRIDS / f"{n}.toml") for n in ("tiny", "table2", "table3"))
    assert [c.key for c in tiny.cells()] == [
        "Pendulum-v1/improved/epsilon/seed0",
        "Pendulum-v1/oracle/-/seed0",
    ]
    # Table 2: 2 envs x (improved, drex, oracle) x 5 seeds, each at its preset's noise.
    assert len(t2.cells()) == 30 and t2.timesteps == 1_000_000
    assert {(c.variant, c.noise) for c in t2.cells()} == {
        ("improved", "ou"), ("drex", "epsilon"), ("oracle", None)}
    # Table 3 adds the other noise types; its ou cells are Table 2's.
    assert len(t3.cells()) == 12 and {c.noise for c in t3.cells()} == {"gaussian", "epsilon"}
    assert not {c.key for c in t2.cells()} & {c.key for c in t3.cells()}
    # Table 2's Hopper rows with SB3's default PPO: same cells, other PPO settings.
    sb3 = load_grid(GRIDS / "table2_sb3.toml")
    assert sb3.ppo == "sb3" and t2.ppo == t3.ppo == "zoo"
    assert {c.key for c in sb3.cells()} == {c.key for c in t2.cells() if c.env_id == "Hopper-v5"}
    # The still-pose prior: table2_sb3's improved cells with one knob changed.
    still = load_grid(GRIDS / "hopper_still_sb3.toml")
    assert still.ppo == "sb3" and still.fit == {"still_pose_level": 0.8}
    assert {c.key for c in still.cells()} == {c.key for c in sb3.cells() if c.variant == "improved"}
    for c in still.cells():
        assert still.fit_config(c) == {**sb3.fit_config(c), "still_pose_level": 0.8}
    # PPO's horizon: table2_sb3's improved and oracle cells with gamma 0.999.
    gamma = load_grid(GRIDS / "hopper_gamma_sb3.toml")
    assert gamma.ppo == "sb3" and gamma.ppo_kwargs == {"gamma": 0.999} and gamma.fit == {}
    assert {c.key for c in gamma.cells()} == {
        c.key for c in sb3.cells() if c.variant in ("improved", "oracle")}
    for c in gamma.cells():
        assert gamma.fit_config(c) == sb3.fit_config(c)
    # ... and on HalfCheetah, Table 2's improved cells with the same knob.
    hc = load_grid(GRIDS / "halfcheetah_still.toml")
    assert hc.ppo == "zoo" and hc.fit == {"still_pose_level": 0.8}
    assert (hc.timesteps, hc.eval_episodes) == (t2.timesteps, t2.eval_episodes)
    assert {c.key for c in hc.cells()} == {
        c.key for c in t2.cells() if c.variant == "improved" and c.env_id == "HalfCheetah-v5"}
    for c in hc.cells():
        assert hc.fit_config(c) == {**t2.fit_config(c), "still_pose_level": 0.8}
    # Policy selection: table2_sb3's and hopper_still_sb3's improved cells, same fits.
    for name, like in (("hopper_select_sb3", sb3), ("hopper_still_select_sb3", still),
                       ("halfcheetah_select", t2)):
        sel = load_grid(GRIDS / f"{name}.toml")
        assert (sel.select_every, sel.select_episodes, sel.ppo) == (50_000, 5, like.ppo)
        assert {c.key for c in sel.cells()} == {
            c.key for c in like.cells() if c.variant == "improved" and c.env_id in sel.envs}
        for c in sel.cells():
            assert sel.fit_config(c) == like.fit_config(c)
    # Averaging fits: the same improved cells with n_fits = 5 (and selection).
    for name, like in (("halfcheetah_fits5", t2), ("hopper_fits5_sb3", sb3)):
        avg = load_grid(GRIDS / f"{name}.toml")
        assert avg.fit == {"n_fits": 5} and avg.ppo == like.ppo
        assert (avg.timesteps, avg.eval_episodes, avg.select_every) == (1_000_000, 10, 50_000)
        assert {c.key for c in avg.cells()} == {
            c.key for c in like.cells() if c.variant == "improved" and c.env_id in avg.envs}
        for c in avg.cells():
            assert avg.fit_config(c) == {**like.fit_config(c), "n_fits": 5}
    # Longer reward learning: Table 2's HalfCheetah cells, and on Hopper with the prior.
    for name, like, knobs in (
        ("halfcheetah_patience20", t2, {"reward_patience": 20}),
        ("hopper_patience20_still_sb3", sb3, {"reward_patience": 20, "still_pose_level": 0.8}),
    ):
        long = load_grid(GRIDS / f"{name}.toml")
        assert long.fit == knobs and long.ppo == like.ppo
        assert (long.timesteps, long.eval_episodes, long.select_every) == (1_000_000, 10, 50_000)
        assert {c.key for c in long.cells()} == {
            c.key for c in like.cells() if c.variant == "improved" and c.env_id in long.envs}
        for c in long.cells():
            assert long.fit_config(c) == {**like.fit_config(c), **knobs}
    # The prior-plus-selection recipe again, on seeds no variant has used.
    fresh = load_grid(GRIDS / "hopper_still_select_sb3_fresh.toml")
    picked = load_grid(GRIDS / "hopper_still_select_sb3.toml")
    # (seeds 11 and 14 added where offset "lifted" gives another model)
    assert fresh.seeds == [5, 6, 7, 8, 9, 11, 14] and not set(fresh.seeds) & set(picked.seeds)
    same = ("envs", "variants", "noise", "timesteps", "eval_episodes", "ppo", "select_every",
            "select_episodes")  # fmt: skip
    _assert_same_knobs(fresh, picked, (*same, "fit"))
    # The preset with selection on the same fresh seeds (no prior).
    sel_fresh = load_grid(GRIDS / "hopper_select_sb3_fresh.toml")
    sel = load_grid(GRIDS / "hopper_select_sb3.toml")
    assert sel_fresh.seeds == list(range(5, 15)) and sel_fresh.fit == sel.fit == {}
    _assert_same_knobs(sel_fresh, sel, same)
    # Offset "lifted" against the recipe on Hopper, and against the preset on Walker2d.
    lifted = load_grid(GRIDS / "hopper_still_select_lifted_fresh.toml")
    assert lifted.seeds == [10, 11, 12, 13, 14] and lifted.fit == {**fresh.fit, "offset": "lifted"}
    floor, lift = (load_grid(GRIDS / f"walker2d_offset_{k}.toml") for k in ("floor", "lifted"))
    assert floor.fit == {} and lift.fit == {"offset": "lifted"}
    _assert_same_knobs(lifted, fresh, same)
    _assert_same_knobs(floor, lift, (*same, "seeds"))
    assert floor.envs == ["Walker2d-v5"] and floor.ppo == "sb3" and floor.select_every is None
    for c in lift.cells():
        assert lift.fit_config(c) == {**floor.fit_config(c), "offset": "lifted"}
    # The still-pose prior on Walker2d: the preset's cells at seeds 0-4, one knob added.
    wstill = load_grid(GRIDS / "walker2d_still.toml")
    assert wstill.seeds == [0, 1, 2, 3, 4] and wstill.fit == {"still_pose_level": 0.8}
    _assert_same_knobs(wstill, floor, same)
    for c in wstill.cells():
        assert wstill.fit_config(c) == {**floor.fit_config(c), "still_pose_level": 0.8}
    # Trying three fits: the preset with selection on seeds no Hopper grid has used.
    tries = load_grid(GRIDS / "hopper_tries_select_sb3.toml")
    assert tries.seeds == list(range(15, 25)) and tries.fit == {"fit_tries": 3}
    _assert_same_knobs(tries, sel_fresh, same)
    others = [g for g in map(load_grid, GRIDS.glob("*.toml"))
              if "Hopper-v5" in g.envs and not g.name.startswith(tries.name)]  # fmt: skip
    assert len(others) >= 10
    assert not _fit_seeds(tries) & set().union(*map(_fit_seeds, others))
    for c in tries.cells():
        assert tries.fit_config(c) == {**sel_fresh.fit_config(c), "fit_tries": 3}
    # ... and the same fits, PPO seeded 200 later.
    again = load_grid(GRIDS / "hopper_tries_select_sb3_ppo200.toml")
    _assert_same_knobs(again, tries, (*same, "seeds", "fit"))
    assert again.ppo_seed_offset == 200 and tries.ppo_seed_offset == 0
    for c in again.cells():
        assert again.fit_config(c) == tries.fit_config(c) and again.ppo_seed(c) == c.seed + 200
    # ... and two PPO runs a cell, on fresh fit seeds.
    runs2 = load_grid(GRIDS / "hopper_tries_ppotries_sb3.toml")
    _assert_same_knobs(runs2, tries, (*same, "fit", "ppo_seed_offset"))
    assert runs2.seeds == list(range(25, 35)) and runs2.ppo_tries == 2 and tries.ppo_tries == 1
    before = [g for g in others if g.name != runs2.name] + [tries]
    assert len(before) == len(others) and not _fit_seeds(runs2) & set().union(
        *map(_fit_seeds, before))  # fmt: skip


def test_the_later_hopper_grids_are_what_results_md_declares():
    """The two-run grids on fresh seeds, and the baseline reruns closer to D-REX's code."""
    same = ("envs", "variants", "noise", "timesteps", "eval_episodes", "ppo", "select_every",
            "select_episodes", "ppo_tries", "ppo_seed_offset")  # fmt: skip
    prior = load_grid(GRIDS / "hopper_still_ppotries_sb3_fresh.toml")
    assert prior.fit == {"still_pose_level": 0.8} and prior.ppo_tries == 2
    assert (prior.ppo, prior.select_every, prior.rescore_episodes) == ("sb3", 50_000, 0)
    new = load_grid(GRIDS / "hopper_still_lifted_rescore_sb3_fresh.toml")
    _assert_same_knobs(new, prior, same)
    assert new.fit == {**prior.fit, "offset": "lifted"} and new.rescore_episodes == 10
    assert new.seeds == list(range(45, 55))
    # ... and the same recipe, unchanged, on ten more seeds (twenty-seventh session).
    again = load_grid(GRIDS / "hopper_recipe_sb3_fresh2.toml")
    _assert_same_knobs(again, new, (*same, "fit", "rescore_episodes"))
    assert again.seeds == list(range(55, 65))
    # Fresh: no fit seed (fit tries included) of any other Hopper grid.
    hopper = [g for g in map(load_grid, GRIDS.glob("*.toml")) if "Hopper-v5" in g.envs]
    for grid in (new, again):
        used = set().union(*(_fit_seeds(g) for g in hopper if g.name != grid.name))
        assert not set(grid.seeds) & used, grid.name
    # The baseline with D-REX's three options: Table 2's drex cells, and table2_sb3's.
    options = {"short_rollouts": "whole", "pairs_per_net": True, "reward_weight_decay": 0.02,
               "decay_biases": False}  # fmt: skip
    for name, like in (("table2_drex_released", "table2"),
                       ("table2_drex_released_sb3", "table2_sb3")):  # fmt: skip
        grid, base = load_grid(GRIDS / f"{name}.toml"), load_grid(GRIDS / f"{like}.toml")
        assert grid.fit == options and grid.ppo == base.ppo
        assert {c.key for c in grid.cells()} == {
            c.key for c in base.cells() if c.variant == "drex"}  # fmt: skip
        for c in grid.cells():
            assert grid.fit_config(c) == {**base.fit_config(c), **options}


def _fit_seeds(g):
    """Every single fit a grid makes, n_fits and fit_tries included."""
    k = max(g.fit.get("n_fits", 1), g.fit.get("fit_tries", 1))
    return {s + FIT_SEED_STRIDE * i for s in g.seeds for i in range(k)}


def _assert_same_knobs(grid, like, knobs):
    for knob in knobs:
        assert getattr(grid, knob) == getattr(like, knob), knob


def _grid_file(tmp_path, body: str):
    p = tmp_path / "g.toml"
    p.write_text(body)
    return p


BASE = f"""name = "g"
envs = ["Pendulum-v1"]
variants = ["improved", "oracle"]
seeds = [0]
timesteps = 128
[demos]
"Pendulum-v1" = "{DEMOS.as_posix()}"
"""


@pytest.mark.parametrize(
    "body, match",
    [
        ('colour = "red"\n' + BASE, r"unknown key\(s\) \['colour'\]"),
        (BASE.replace("seeds = [0]\n", ""), "`seeds` is missing"),
        (BASE.replace("timesteps = 128\n", ""), "`timesteps` is missing"),
        (BASE.replace('"improved", "oracle"', '"improved", "gail"'), r"Received \['gail'\]"),
        (BASE.replace("timesteps = 128", "timesteps = 0"), "`timesteps` .* positive integer"),
        (BASE.replace("timesteps = 128", 'timesteps = "1M"'), "`timesteps` .* positive integer"),
        (BASE.replace("seeds = [0]", 'seeds = ["a"]'), "`seeds` .* list of integers"),
        (BASE.replace('envs = ["Pendulum-v1"]', 'envs = "Pendulum-v1"'), "`envs` .* list"),
        (BASE.replace("seeds = [0]", 'seeds = [0]\nnoise = ["pink"]'), "`noise` .* among"),
        (BASE + "[fit]\nhorizon = 60\nbogus_knob = 1\n", r"\[fit\] in g.toml.*bogus_knob"),
        (BASE + "[fit]\nnoise_levels = 1\n", "`noise_levels` should be at least 2"),
        (BASE + "[fit]\nseed = 3\n", "`seed` cannot be set in \\[fit\\]"),
        ('ppo = "td3"\n' + BASE, r"`ppo` in g.toml should be one of \('zoo', 'sb3'\)"),
        (BASE.replace(DEMOS.as_posix(), "nowhere.npz"), "demos for Pendulum-v1 .* do not exist"),
        (BASE.split("[demos]")[0], r"\[demos\] in g.toml has no entry for 'Pendulum-v1'"),
        ("envs = [", "not valid TOML"),
        ('seed = [0]\n' + BASE, r"unknown key\(s\) \['seed'\] .*did you mean `seeds`"),
        (BASE + "[fit]\nn_pair = 3\n", r"knob `n_pair`; did you mean `n_pairs`"),
        (BASE.replace("seeds = [0]", "seeds = [0, 1, 0]"), r"`seeds` .* not repeat .* \[0\]"),
        (BASE.replace('"improved", "oracle"', '"oracle", "oracle"'), r"`variants` .* not repeat"),
        (BASE.replace("Pendulum-v1", "Pendulm-v1"), r"`envs` in g.toml: 'Pendulm-v1' cannot"),
        (BASE.replace('envs = ["Pendulum-v1"]', 'envs = ["CartPole-v1"]').replace(
            '"Pendulum-v1" =', '"CartPole-v1" ='), r"\[demos\] 'CartPole-v1' .* does not fit"),
        ('name = 5\n' + BASE.replace('name = "g"\n', ""), r"`name` in g.toml should be"),
        ("ppo_seed_offset = -1\n" + BASE, r"`ppo_seed_offset` .* non-negative integer"),
    ],
)
@pytest.mark.filterwarnings("ignore:`env_id` in .* but the env checked against")  # CartPole case
def test_load_grid_errors(tmp_path, body, match):
    with pytest.raises(ValueError, match=match):
        load_grid(_grid_file(tmp_path, body))


def test_grid_ppo_settings(tmp_path):
    """``ppo = "sb3"`` is part of a cell's fingerprint; the default (the zoo's settings,
    which every grid used before the key existed) leaves the fingerprint as it was."""
    zoo = load_grid(_grid_file(tmp_path, BASE))
    same = load_grid(_grid_file(tmp_path, 'ppo = "zoo"\n' + BASE))
    sb3 = load_grid(_grid_file(tmp_path, 'ppo = "sb3"\n' + BASE))
    assert (zoo.ppo, sb3.ppo) == ("zoo", "sb3")
    for cell in zoo.cells():
        assert zoo.fingerprint(cell) == same.fingerprint(cell) != sb3.fingerprint(cell)
    old = type(zoo)(**{k: v for k, v in zoo.__dict__.items() if k != "ppo"})
    assert old.fingerprint(zoo.cells()[0]) == zoo.fingerprint(zoo.cells()[0])


def test_load_grid_checks_noise_against_the_actions(tmp_path):
    body = BASE.replace("Pendulum-v1", "CartPole-v1").replace("seeds = [0]", 'seeds = [0]\n'
                                                              'noise = ["gaussian", "preset"]')
    with pytest.raises(ValueError, match=r"\['gaussian'\] need a Box action space, and "
                                         r"CartPole-v1 has Discrete actions"):
        load_grid(_grid_file(tmp_path, body))
    with pytest.raises(FileNotFoundError, match=r"grid file '.*nope.toml' does not exist"):
        load_grid(tmp_path / "nope.toml")
    zero = load_grid(_grid_file(tmp_path, "ppo_seed_offset = 0\n" + BASE))  # the default
    assert zero.ppo_seed_offset == 0
    assert zero.fingerprint(zero.cells()[0]) == load_grid(_grid_file(tmp_path, BASE)).fingerprint(
        zero.cells()[0])


def test_load_grid_oracle_only_needs_no_demos(tmp_path):
    body = BASE.split("[demos]")[0].replace('"improved", "oracle"', '"oracle"')
    grid = load_grid(_grid_file(tmp_path, body))
    assert [c.key for c in grid.cells()] == ["Pendulum-v1/oracle/-/seed0"]


def test_cells_are_seed_major():
    grid = load_grid(TINY)
    grid = type(grid)(**{**grid.__dict__, "seeds": [0, 1], "noise": ["epsilon", "ou"]})
    assert [(c.seed, c.variant, c.noise) for c in grid.cells()] == [
        (0, "improved", "epsilon"), (0, "improved", "ou"), (0, "oracle", None),
        (1, "improved", "epsilon"), (1, "improved", "ou"), (1, "oracle", None),
    ]  # fmt: skip


# --------------------------------------------------------------------------- running
def _check_line(line: dict, cell: Cell, timesteps: int):
    assert line["cell"] == cell.key and line["grid"] == "tiny"
    assert (line["env_id"], line["variant"], line["noise"], line["seed"]) == (
        cell.env_id, cell.variant, cell.noise, cell.seed)  # fmt: skip
    assert line["timesteps"] == timesteps
    ev = line["train"]["eval"]
    assert ev["episodes"] == 2 and len(ev["true_returns"]) == 2
    assert ev["true_mean"] == pytest.approx(sum(ev["true_returns"]) / 2)
    assert line["train"]["ppo"]["source"]
    assert line["wall_s"] > 0 and line["host"]["cpus"] >= 1
    if cell.variant == "oracle":
        assert line["fit"] is None and ev["learned_returns"] is None
    else:
        fit = line["fit"]
        assert set(fit["pair_accuracy"]) == {"train", "val"}
        assert fit["times_s"]["total"] > 0 and len(fit["demo_returns"]) >= 1
        assert fit["idle"]["zero_action_steps"] >= 1 and "tries" not in fit  # no fit_tries
        assert len(ev["learned_returns"]) == 2
        assert (REPO_ROOT / fit["model_dir"]).is_dir() or os.path.isdir(fit["model_dir"])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny grid, run once on the local executor (two spawned workers)."""
    tmp = tmp_path_factory.mktemp("tiny")
    grid, results = load_grid(TINY), tmp / "results.jsonl"
    logs: list[str] = []
    t0 = time.perf_counter()
    lines = run_grid(grid, results, workers=2, workdir=tmp / "runs", log=logs.append)
    return grid, results, lines, logs, time.perf_counter() - t0


def test_tiny_grid_local(tiny_run):
    grid, results, lines, logs, _ = tiny_run
    assert logs[0] == "2 of 2 cells to run"
    assert sorted(line["cell"] for line in lines) == sorted(c.key for c in grid.cells())
    by_key = {line["cell"]: line for line in lines}
    for cell in grid.cells():
        _check_line(by_key[cell.key], cell, grid.timesteps)
    assert [json.loads(s) for s in results.read_text().splitlines()] == lines
    assert done_cells(results) == {c.key for c in grid.cells()}
    assert any(m.startswith("done Pendulum-v1/oracle/-/seed0 in ") for m in logs)


def test_rerun_skips_done_cells(tiny_run, tmp_path):
    grid, results, _, _, _ = tiny_run
    before = results.read_bytes()
    logs: list[str] = []
    assert run_grid(grid, results, workdir=tmp_path / "runs", log=logs.append) == []
    assert logs == ["0 of 2 cells to run"]
    assert results.read_bytes() == before


def test_a_changed_budget_is_not_done(tiny_run):
    """Lines run with another PPO budget do not count as done for this grid."""
    grid, results, _, _, _ = tiny_run
    assert done_cells(results, timesteps=grid.timesteps) == {c.key for c in grid.cells()}
    assert done_cells(results, timesteps=2 * grid.timesteps) == set()


def test_other_ppo_settings_are_not_done(tiny_run, tmp_path):
    """A grid with ``ppo = "sb3"`` does not take the zoo's lines as done, and a line
    that records no settings (written before the key existed) was run with the zoo's."""
    grid, results, _, _, _ = tiny_run
    rows = [json.loads(s) for s in results.read_text().splitlines()]
    assert {r["ppo"] for r in rows} == {"zoo"}
    assert done_cells(results, ppo="zoo") == {c.key for c in grid.cells()}
    assert done_cells(results, ppo="sb3") == set()
    legacy = tmp_path / "legacy.jsonl"
    legacy.write_text("".join(json.dumps({k: v for k, v in r.items() if k != "ppo"}) + "\n"
                              for r in rows))  # fmt: skip
    assert done_cells(legacy, ppo="zoo") == {c.key for c in grid.cells()}
    assert done_cells(legacy, ppo="sb3") == set()


def test_a_sb3_grid_trains_with_sb3_settings(tmp_path):
    body = ('name = "s"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [0]\ntimesteps = 64\neval_episodes = 1\n")  # fmt: skip
    grid, results = load_grid(_grid_file(tmp_path, body)), tmp_path / "r.jsonl"
    (line,) = run_grid(grid, results, workers=1, workdir=tmp_path / "runs")
    assert line["ppo"] == "sb3" and "ppo_kwargs" not in line  # only where a grid has them
    assert line["train"]["ppo"]["source"].startswith("stable-baselines3 defaults")
    assert done_cells(results, ppo="sb3") == {line["cell"]} and not done_cells(results, ppo="zoo")


def test_a_grid_overrides_ppo_arguments(tmp_path):
    """``[ppo_kwargs]`` replaces single PPO arguments for every cell: the line records
    them, its fingerprint differs from the same grid without them, and typos fail."""
    body = ('name = "s"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [0]\ntimesteps = 64\neval_episodes = 1\n")  # fmt: skip
    plain = load_grid(_grid_file(tmp_path, body))
    grid = load_grid(_grid_file(tmp_path, body + "[ppo_kwargs]\ngamma = 0.9\nn_epochs = 1\n"))
    cell = grid.cells()[0]
    assert grid.ppo_kwargs == {"gamma": 0.9, "n_epochs": 1} and plain.ppo_kwargs == {}
    assert grid.fingerprint(cell) != plain.fingerprint(cell)
    (line,) = run_grid(grid, tmp_path / "r.jsonl", workers=1, workdir=tmp_path / "runs")
    assert line["ppo_kwargs"] == {"gamma": 0.9, "n_epochs": 1}
    ppo = line["train"]["ppo"]
    assert ppo["overrides"] == {"gamma": 0.9, "n_epochs": 1}
    assert ppo["settings"]["gamma"] == 0.9 and ppo["source"].endswith("+ overrides")
    report = write_report([tmp_path / "r.jsonl"], tmp_path / "report", grids=[grid])
    assert "+ overrides: gamma = 0.9, n_epochs = 1" in report.read_text()  # named, not implied
    with pytest.raises(ValueError, match=r"\[ppo_kwargs\] in g.toml.* unknown: \['gama'\]"):
        load_grid(_grid_file(tmp_path, body + "[ppo_kwargs]\ngama = 0.9\n"))
    with pytest.raises(ValueError, match=r"mix PPO settings"):
        write_report([_write(tmp_path / "m.jsonl", [
            {**_row("Hopper-v5", "oracle", None, 0, 1.0, grid="s"), "ppo": "sb3"},
            {**_row("Hopper-v5", "oracle", None, 1, 1.0, grid="s"), "ppo": "sb3",
             "ppo_kwargs": {"gamma": 0.999}}])], grids=[])  # fmt: skip


def test_torn_last_line_is_rerun(tiny_run, tmp_path):
    """A stop in the middle of the last write: that cell runs again, and its new line
    starts on a line of its own instead of being glued to the torn one."""
    grid, results, _, _, _ = tiny_run
    copy = tmp_path / "results.jsonl"
    rows = results.read_text().splitlines()
    oracle = next(i for i, s in enumerate(rows) if "/oracle/" in s)
    kept = [s for i, s in enumerate(rows) if i != oracle]
    torn = rows[oracle][: len(rows[oracle]) // 2]  # no newline: cut mid-write
    copy.write_text("\n".join(kept) + "\n" + torn)
    assert done_cells(copy) == {"Pendulum-v1/improved/epsilon/seed0"}
    lines = run_grid(grid, copy, workers=1, workdir=tmp_path / "runs")
    assert [line["cell"] for line in lines] == ["Pendulum-v1/oracle/-/seed0"]
    text = copy.read_text().splitlines()
    assert text[-2] == torn and json.loads(text[-1]) == lines[0]
    assert done_cells(copy) == {c.key for c in grid.cells()}
    assert len(read_results([copy])) == 2


def test_a_failed_cell_does_not_stop_the_others(tmp_path):
    body = (
        'name = "f"\nenvs = ["NoSuchEnv-v0", "Pendulum-v1"]\nvariants = ["oracle"]\n'
        "seeds = [0]\ntimesteps = 64\neval_episodes = 1\n"
    )
    # load_grid would refuse the env at once; skip its checks to fail one cell at run time
    grid = load_grid(_grid_file(tmp_path, body), check_envs=False)
    results = tmp_path / "r.jsonl"
    logs: list[str] = []
    with pytest.raises(RuntimeError, match=r"1 of 2 cells failed \(NoSuchEnv-v0/oracle/-/seed0\)"):
        run_grid(grid, results, workers=1, workdir=tmp_path / "runs", log=logs.append)
    assert done_cells(results) == {"Pendulum-v1/oracle/-/seed0"}
    assert any(m.startswith("FAILED NoSuchEnv-v0/oracle/-/seed0: ") for m in logs)


PARENT = """
import concurrent.futures as cf, multiprocessing as mp, os, time
from gym_drex.bench import grid as bench

if __name__ == "__main__":
    pool = cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                  initializer=bench._init_local_worker, initargs=(os.getpid(),))
    print(pool.submit(os.getpid).result(), flush=True)
    pool.submit(time.sleep, 600)
    time.sleep(600)
"""


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has exited, and only waits for its new parent


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_local_workers_exit_when_the_grid_process_is_killed(tmp_path):
    """A killed grid must not leave its workers training cells nobody can record."""
    import signal
    import subprocess
    import sys

    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}  # fmt: skip
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              env=env)  # fmt: skip
    try:
        worker = int(parent.stdout.readline())
        assert _running(worker)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(worker), "the worker outlived its grid process"
    finally:
        parent.kill()


def test_unknown_executor(tmp_path):
    with pytest.raises(ValueError, match="`executor` should be 'local' or 'ray'"):
        run_grid(load_grid(TINY), tmp_path / "r.jsonl", executor="dask")


@pytest.mark.expensive  # Ray's startup on a 2-core machine: ~20-40 s in all
def test_tiny_grid_ray(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")
    # Ray's workers are fresh interpreters: they must import this checkout's gym_drex.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))  # fmt: skip
    grid, results = load_grid(TINY), tmp_path / "results.jsonl"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        lines = run_grid(grid, results, executor="ray", workdir=tmp_path / "runs")
        assert ray.is_initialized()  # started by the caller: left running for it
    finally:
        ray.shutdown()
    by_key = {line["cell"]: line for line in lines}
    assert sorted(by_key) == sorted(c.key for c in grid.cells())
    for cell in grid.cells():
        _check_line(by_key[cell.key], cell, grid.timesteps)
    assert done_cells(results) == set(by_key)
    # A rerun is a no-op and does not even need Ray to start.
    assert run_grid(grid, results, executor="ray", workdir=tmp_path / "runs") == []


def test_cli_bench_tiny_is_resumable(tiny_run, tmp_path, capsys):
    """``gym-drex bench GRID -r RESULTS`` on a finished grid: nothing to do."""
    grid, results, _, _, _ = tiny_run
    copy = tmp_path / "r.jsonl"
    copy.write_bytes(results.read_bytes())
    assert main(["bench", str(TINY), "-r", str(copy), "--workdir", str(tmp_path / "runs")]) == 0
    assert "0 cells finished" in capsys.readouterr().out
    assert main(["bench"]) == 1  # neither a grid nor --report


def test_the_progress_line_leads_with_the_kept_policy():
    """With selection on, a cell's line gives the kept policy's return, then the final's."""
    from gym_drex.bench.grid import _done_message

    line = _row("Hopper-v5", "improved", "ou", 3, 1834.5)
    assert _done_message(line).endswith(": true return 1834.5")
    line["train"]["eval_selected"] = {"true_mean": 3281.6}
    assert _done_message(line) == ("done Hopper-v5/improved/ou/seed3 in 910.0 s: "
                                   "true return 3281.6 (kept), 1834.5 (final)")  # fmt: skip


# --------------------------------------------------------------------------- report
def _row(env, variant, noise, seed, score, *, grid="table2", steps=1_000_000,
         demo=(700.0, 800.0), node="vm"):  # fmt: skip
    fit = None
    if variant != "oracle":
        fit = {"times_s": {"bc": 6.0, "rollouts": 60.0, "reward": 110.0, "export": 4.0,
                           "total": 180.0},
               "pair_accuracy": {"train": 0.91, "val": 0.88}, "pearson": 0.975,
               "spearman": 0.962, "demo_returns": list(demo)}  # fmt: skip
    return {
        "cell": f"{env}/{variant}/{noise or '-'}/seed{seed}", "grid": grid, "env_id": env,
        "variant": variant, "noise": noise, "seed": seed, "timesteps": steps, "fit": fit,
        "train": {"eval": {"episodes": 10, "true_mean": float(score),
                           "true_returns": [float(score)] * 10,
                           "learned_returns": None if fit is None else [42.0] * 10},
                  "times_s": {"train": 720.0, "eval": 6.0}, "steps_per_s": 1388.9,
                  "ppo": {"source": f"rl-zoo3 2.9.2 hyperparams/ppo.yml [{env[:-1]}4]"},
                  "versions": {"gym_drex": "0.1.0"}},
        "wall_s": 910.0, "host": {"node": node, "cpus": 2},
        "finished": f"2026-12-13T12:{seed:02d}:00Z",
    }  # fmt: skip


def _write(path, rows, torn: str = ""):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + torn)
    return path


def _section(text: str, title: str) -> str:
    return text.split(title, 1)[1].split("\n## ", 1)[0]


def _table_row(section: str, first_cell: str) -> list[str]:
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0] == first_cell:
            return cells
    raise AssertionError(f"no row {first_cell!r} in:\n{section}")


def test_report_all_variants(tmp_path):
    hc = "HalfCheetah-v5"
    # Table 2 takes each method at its preset's noise: improved ou, baseline epsilon.
    rows = [_row(hc, "improved", "ou", s, 3700 + 100 * s) for s in range(5)]
    rows += [_row(hc, "drex", "epsilon", s, 1500 + 50 * s) for s in range(5)]
    rows += [_row(hc, "oracle", None, s, 1600 + 10 * s) for s in range(5)]
    rows += [_row(hc, "improved", n, s, 500 + s, grid="table2") for n in ("gaussian", "epsilon")
             for s in range(3)]  # fmt: skip
    results = _write(tmp_path / "table2.jsonl", rows, torn='{"cell": "HalfCh')
    out = write_report([results])
    assert out == tmp_path / "REPORT-table2.md"
    assert (tmp_path / "REPORT-table2-returns.png").stat().st_size > 1000
    text = out.read_text()
    assert "![true return per variant](REPORT-table2-returns.png)" in text

    t2 = _section(text, "## 1. Table 2")
    # demonstrator: avg 750, max 800 of its 2 episodes; paper 711 / 844
    assert _table_row(t2, "demonstrator")[1:4] == ["2 episodes", "750", "800"]
    assert _table_row(t2, "demonstrator")[7:9] == ["711", "844"]
    imp = _table_row(t2, "improved")  # seeds 3700..4100: avg 3900, std 158.1 (ddof 1)
    assert imp[1:7] == ["5", "3900", "4100", "158", "0.04", "5.20"]
    assert imp[7:11] == ["2060", "2323", "110", f"{2060 / 711:.2f}"]
    base = _table_row(t2, "baseline D-REX")
    assert base[1:4] == ["5", "1600", "1700"] and base[7:10] == ["1584", "1809", "128"]
    oracle = _table_row(t2, "oracle (true reward)")
    assert oracle[1:3] == ["5", "1620"] and oracle[7] == "—"
    assert "- improved / demonstrator: 5.20x, goal >= 5.0x: met" in t2
    assert "goal below the paper's 0.05: met" in t2
    assert "on the mean: met (higher mean)" in t2

    t3 = _section(text, "## 2. Table 3")
    assert _table_row(t3, hc)[:9] == [hc, "improved", "epsilon", "3", "501", "1", "0.00",
                                      "2060", "110"]  # fmt: skip
    assert "| improved | ou | 5 | 3900 | 158 | 0.04 | 1220 | 938 |" in t3

    cost = _section(text, "## 3. Cost")
    imp_cost = _table_row(cost, hc)  # the first HalfCheetah row is the improved one
    # fit 3 min; phases; PPO 12 min; eval 0.1; fit + train 15 min = 0.75x of 20 min
    assert imp_cost[2:5] == ["improved", "vm (2 CPUs)", "11"]
    assert imp_cost[5:16] == ["3.00", "0.10", "1.00", "1.83", "0.07", "12.00", "0.10",
                              "15.00", "0.75x", "0.25x", "1389"]  # fmt: skip
    assert "rl-zoo3 2.9.2 hyperparams/ppo.yml [HalfCheetah-v4]" in cost

    fid = _section(text, "## 4. Reward fidelity")
    assert _table_row(fid, f"`{hc}/drex/epsilon/seed4`")[2:8] == [
        "0.910", "0.880", "0.975", "0.962", "1700", "42.0"]  # fmt: skip
    assert "/oracle/" not in fid  # nothing was fitted for the oracle


@pytest.mark.parametrize(
    "improved, verdict",
    [
        # mean 902 (std 158) against the baseline's 1000 (std 316): a tie, lower std
        (
            [702, 802, 902, 1002, 1102],
            "met: a lower mean, but a tie (the gap, 98, is within the baseline's std "
            "across seeds, 316) with a lower std (158)",
        ),
        # mean 600: the gap (400) is more than the baseline's std
        ([400, 500, 600, 700, 800], "**not met**"),
    ],
)
def test_report_improved_against_baseline_verdict(tmp_path, improved, verdict):
    """The goal: improved beats the baseline on the mean, or ties it with lower variance."""
    hc = "HalfCheetah-v5"
    rows = [_row(hc, "improved", "ou", s, v) for s, v in enumerate(improved)]
    rows += [_row(hc, "drex", "epsilon", s, 600 + 200 * s) for s in range(5)]
    text = write_report([_write(tmp_path / "table2.jsonl", rows)]).read_text()
    mean = sum(improved) // len(improved)
    assert f"- improved {mean} vs baseline 1000 on the mean: {verdict}" in text


def test_report_missing_variants_are_shown(tmp_path):
    """Hopper has two improved seeds and nothing else: every other planned variant is
    shown with n = 0, the short one with its n of planned, and the missing cells listed."""
    grids, results_dir = tmp_path / "grids", tmp_path / "results"
    grids.mkdir()
    results_dir.mkdir()
    (grids / "table2.toml").write_text(
        (GRIDS / "table2.toml").read_text().replace("../demos/", f"{GRIDS.parent}/demos/")
    )
    rows = [_row("Hopper-v5", "improved", "ou", s, 900 + s, demo=(1000, 1040))
            for s in range(2)]  # fmt: skip
    results = _write(results_dir / "table2.jsonl", rows)
    text = write_report(results, tmp_path / "out").read_text()  # grids found in ../grids/
    t2 = _section(text, "## 1. Table 2")
    hopper = t2.split("### Hopper-v5", 1)[1]
    assert _table_row(hopper, "improved")[1] == "2 of 5"
    assert _table_row(hopper, "baseline D-REX")[1] == "n = 0 of 5 (not run)"
    assert _table_row(hopper, "oracle (true reward)")[1] == "n = 0 of 5 (not run)"
    assert _table_row(hopper, "baseline D-REX")[7:10] == ["2072", "3023", "1574"]
    assert "improved vs baseline: not decidable yet" in hopper
    # table2.toml plans the improved preset at its own noise only: no Table 3 table.
    assert "No cell here uses another noise type" in _section(text, "## 2. Table 3")
    assert "goal >= 2.5x: **not met**" in hopper  # 900 / 1020 = 0.88x
    # HalfCheetah is planned but has no result at all: still a section, all n = 0.
    cheetah = t2.split("### HalfCheetah-v5", 1)[1].split("###", 1)[0]
    assert _table_row(cheetah, "demonstrator")[1] == "n = 0 (no fitted cell)"
    for name in ("improved", "baseline D-REX", "oracle (true reward)"):
        assert _table_row(cheetah, name)[1] == "n = 0 of 5 (not run)"
    missing = _section(text, "## 5. Planned cells")
    assert "28 of 30 planned cells have no result yet" in missing
    assert "- `Hopper-v5/drex/epsilon/seed0` (1M steps)" in missing
    assert "`Hopper-v5/improved/ou/seed0`" not in missing
    assert (tmp_path / "out" / "REPORT-table2-returns.png").is_file()


def test_report_without_grid_files_says_so(tmp_path):
    results = _write(tmp_path / "r.jsonl", [_row("Hopper-v5", "oracle", None, 0, 1029.0)])
    text = write_report([results]).read_text()
    t2 = _section(text, "## 1. Table 2")
    assert _table_row(t2, "improved")[1] == "n = 0 (not run)"
    assert _table_row(t2, "baseline D-REX")[1] == "n = 0 (not run)"
    assert _table_row(t2, "oracle (true reward)")[1:3] == ["1", "1029"]
    assert "Planned cells unknown for `table2`: no grid file found." in text


def test_report_combines_files_and_budgets(tmp_path):
    """Two results files (two grids) make one report.md; the same env at two budgets
    gets a section per budget rather than mixing them."""
    a = _write(tmp_path / "a.jsonl", [_row("Hopper-v5", "oracle", None, 0, 1000.0)])
    b = _write(tmp_path / "b.jsonl", [
        _row("Hopper-v5", "oracle", None, 0, 50.0, grid="tiny", steps=256),
        _row("Pendulum-v1", "improved", "epsilon", 0, -1300.0, grid="tiny", steps=256,
             demo=(-430.0, -410.0)),
    ])  # fmt: skip
    out = write_report([a, b], tmp_path / "rep", grids=[])
    assert out == tmp_path / "rep" / "report.md"
    text = out.read_text()
    assert "### Hopper-v5 (1M steps)" in text and "### Hopper-v5 (256 steps)" in text
    pend = text.split("### Pendulum-v1", 1)[1].split("##", 1)[0]
    assert _table_row(pend, "improved")[6] == "—"  # no ratio against a negative demo avg
    assert set(PAPER_TABLE2) == {"Hopper", "HalfCheetah"}


def test_report_last_duplicate_wins(tmp_path):
    """A cell run twice (say, again on another machine): the line read last counts."""
    first = _row("Hopper-v5", "oracle", None, 0, 100.0)
    again = _row("Hopper-v5", "oracle", None, 0, 200.0, node="gpu-box")
    a = _write(tmp_path / "a.jsonl", [first])
    b = _write(tmp_path / "b.jsonl", [again])
    for files, want in (([a, b], "200"), ([b, a], "100")):
        text = write_report(files, tmp_path / "rep", grids=[]).read_text()
        assert _table_row(_section(text, "## 1. Table 2"), "oracle (true reward)")[1:3] == [
            "1", want]  # fmt: skip


def test_report_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="results file not found"):
        write_report([tmp_path / "nope.jsonl"])
    with pytest.raises(ValueError, match="at least one results file"):
        write_report([])
    zoo = _row("Hopper-v5", "oracle", None, 0, 1000.0)
    sb3 = {**_row("Hopper-v5", "oracle", None, 0, 3000.0, grid="s"), "ppo": "sb3"}
    mixed = _write(tmp_path / "m.jsonl", [zoo, sb3])
    with pytest.raises(ValueError, match=r"mix PPO settings \(sb3, zoo\)"):
        write_report([mixed], grids=[])


def test_report_shows_only_the_lines_the_grid_takes_as_done(tmp_path):
    """A line of another fingerprint (other grid settings) or of a seed the grid no
    longer plans stays out of the tables, listed as superseded with the reason."""
    grid = load_grid(TINY)
    oracle = grid.cells()[1]
    now = grid.fingerprint(oracle)
    rows = [{**_row("Pendulum-v1", "oracle", None, 0, -150.0, grid="tiny", steps=256),
             "fingerprint": now},
            {**_row("Pendulum-v1", "oracle", None, 0, -999.0, grid="tiny", steps=256),
             "fingerprint": "0" * 16},  # later, but run with other settings
            _row("Pendulum-v1", "oracle", None, 7, -5.0, grid="tiny", steps=256)]  # fmt: skip
    text = write_report([_write(tmp_path / "tiny.jsonl", rows)], grids=[TINY]).read_text()
    t2 = _section(text, "## 1. Table 2")
    assert _table_row(t2, "oracle (true reward)")[1:3] == ["1", "-150"]
    sup = text.split("Superseded results")[1]
    assert f"fingerprint {'0' * 16} -> {now}" in sup and "| -999.0 |" in sup
    assert "`Pendulum-v1/oracle/-/seed7` | -5.0 | not planned by grid `tiny` now" in sup


def test_report_needs_cell_lines_and_names_a_grid_that_does_not_load(tmp_path):
    empty = tmp_path / "e.jsonl"
    empty.write_text('{"foo": 1}\n')
    with pytest.raises(ValueError, match=r"should hold finished cell lines .* none was found"):
        write_report([empty])
    assert main(["bench", "--report", str(empty)]) == 1
    (tmp_path / "g.toml").write_text("colour = 1\n" + BASE)
    rows = [_row("Pendulum-v1", "oracle", None, 0, -150.0, grid="g", steps=128)]
    text = write_report([_write(tmp_path / "g.jsonl", rows)]).read_text()
    assert "Planned cells unknown for `g`: `" in text and "unknown key(s) ['colour']" in text
    with pytest.raises(ValueError, match=r"`--report` takes results JSONL files; '.*g.toml' "
                                         r"is a grid file"):
        from gym_drex.cli import build_parser
        from gym_drex.cli.bench import run

        run(build_parser().parse_args(["bench", "--report", str(tmp_path / "g.jsonl"),
                                       str(tmp_path / "g.toml")]))  # fmt: skip
    assert main(["bench", str(TINY), "-r", str(tmp_path)]) == 1  # a folder, not a file


def test_report_refuses_two_grids_fitting_one_cell_differently(tmp_path):
    """hopper_still_sb3 is table2_sb3's improved cells with one knob changed: the two
    cannot share a table row, and neither grid's lines are superseded by the other's."""
    sb3, still = (GRIDS / "table2_sb3.toml", GRIDS / "hopper_still_sb3.toml")
    a = _write(tmp_path / "a.jsonl", [_row("Hopper-v5", "oracle", None, 0, 1000.0, grid="s")])
    with pytest.raises(ValueError, match=r"grids `table2_sb3` and `hopper_still_sb3` both plan "
                                         r"the cell `Hopper-v5/improved/ou/seed0`"):
        write_report([a], tmp_path / "rep", grids=[sb3, still])
    assert write_report([a], tmp_path / "rep", grids=[sb3]).is_file()  # one at a time is fine


def test_report_merges_two_grids_that_reach_one_cell_by_different_fit_tables(tmp_path):
    """table2_drex_released sets in its [fit] table the knobs the drex preset now has:
    its cells are table2's drex cells, so reported together a line of either grid counts
    for them, and table2's lines fitted with the earlier preset are superseded."""
    t2, rel = load_grid(GRIDS / "table2.toml"), load_grid(GRIDS / "table2_drex_released.toml")
    cell = next(c for c in rel.cells() if c.env_id == "Hopper-v5" and c.seed == 0)
    assert rel.fingerprint(cell) != t2.fingerprint(cell)  # [fit] tables differ...
    assert rel.fit_config(cell) == t2.fit_config(cell)  # ... the knobs they reach do not
    new = {**_row("Hopper-v5", "drex", "epsilon", 0, 1026.7, grid=rel.name),
           "fingerprint": rel.fingerprint(cell)}  # fmt: skip
    new["fit"]["config"] = rel.fit_config(cell)
    old = {**_row("Hopper-v5", "drex", "epsilon", 0, 566.3), "fingerprint": t2.fingerprint(cell)}
    old["fit"]["config"] = {**t2.fit_config(cell), "reward_weight_decay": 1e-4}
    for k in ("short_rollouts", "pairs_per_net", "decay_biases"):
        del old["fit"]["config"][k]  # recorded before the knobs existed
    results = _write(tmp_path / "r.jsonl", [new, old])
    text = write_report([results], tmp_path / "rep", grids=[t2, rel]).read_text()
    hopper = _section(text, "## 1. Table 2").split("### Hopper-v5", 1)[1]
    assert _table_row(hopper, "baseline D-REX")[1:3] == ["1 of 5", "1027"]
    sup = text.split("Superseded results")[1]
    assert "| `Hopper-v5/drex/epsilon/seed0` | 566.3 | decay_biases True -> False" in sup
    # A grid that plans no improved cell judges no improved goal; a mean <= 0 has no
    # std/mean.
    rows = [_row("HalfCheetah-v5", "drex", "epsilon", s, v, grid=rel.name)
            for s, v in enumerate([-700.0, 300.0])]  # fmt: skip
    text = write_report([_write(tmp_path / "n.jsonl", rows)], tmp_path / "n").read_text()
    cheetah = _section(text, "## 1. Table 2").split("### HalfCheetah-v5", 1)[1]
    assert _table_row(cheetah, "baseline D-REX")[2:6] == ["-200", "300", "707", "—"]
    assert "- no improved cells here: the goals are judged where they ran" in cheetah
    assert "improved vs baseline" not in cheetah


def test_cli_report(tmp_path, capsys):
    results = _write(tmp_path / "r.jsonl", [
        _row("Pendulum-v1", "oracle", None, 0, -1400.0, grid="tiny", steps=256)])  # fmt: skip
    assert main(["bench", str(TINY), "--report", str(results),
                 "--report-dir", str(tmp_path / "out")]) == 0  # fmt: skip
    out = tmp_path / "out" / "REPORT-tiny.md"
    assert f"wrote {out}" in capsys.readouterr().out
    text = out.read_text()
    assert "1 of 2 planned cells have no result yet" in text  # planned from GRID
    assert "- `Pendulum-v1/improved/epsilon/seed0` (256 steps)" in text
    assert main(["bench", "--report", str(tmp_path / "missing.jsonl")]) == 1


def test_changed_fit_table_or_demos_reruns_cells(tmp_path):
    """A line whose fingerprint no longer matches the grid does not count as done."""
    import json

    from gym_drex.bench.grid import Grid, done_cells

    demos = tmp_path / "d.npz"
    demos.write_bytes(b"one")
    grid = Grid(name="g", envs=["Pendulum-v1"], variants=["improved", "oracle"],
                noise=["epsilon"], seeds=[0], timesteps=64, demos={"Pendulum-v1": str(demos)},
                fit={"n_pairs": 10})  # fmt: skip
    fit_cell, oracle_cell = grid.cells()
    results = tmp_path / "r.jsonl"
    lines = [{"cell": c.key, "timesteps": 64, "fingerprint": grid.fingerprint(c)}
             for c in (fit_cell, oracle_cell)]  # fmt: skip
    lines.append({"cell": "Pendulum-v1/drex/epsilon/seed0", "timesteps": 64})  # no print
    results.write_text("".join(json.dumps(x) + "\n" for x in lines))
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    assert done_cells(results, timesteps=64, fingerprints=prints) == {
        fit_cell.key, oracle_cell.key, "Pendulum-v1/drex/epsilon/seed0"}
    demos.write_bytes(b"two")  # new demos: the fitted cell reruns, the oracle does not
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    assert fit_cell.key not in done_cells(results, timesteps=64, fingerprints=prints)
    assert oracle_cell.key in done_cells(results, timesteps=64, fingerprints=prints)


def test_changed_preset_defaults_rerun_cells(tmp_path):
    """A fitted line whose recorded config differs from the preset's current one (the
    defaults changed since) is not done, and the report lists it as superseded, even
    once the cell has a current line."""
    grid = Grid(name="g", envs=["Hopper-v5"], variants=["improved", "oracle"],
                noise=["epsilon"], seeds=[0], timesteps=1_000_000,
                demos={"Hopper-v5": str(tmp_path / "d.npz")})  # fmt: skip
    fit_cell, oracle_cell = grid.cells()
    current = _row("Hopper-v5", "improved", "epsilon", 0, 900.0, grid="g")
    current["fit"]["config"] = grid.fit_config(fit_cell)
    old = _row("Hopper-v5", "improved", "epsilon", 0, 500.0, grid="g")
    old["fit"]["config"] = {**grid.fit_config(fit_cell), "reward_hidden": [1024]}
    old["fit"]["config"].pop("eta")  # a knob an old line did not record is not compared
    oracle = _row("Hopper-v5", "oracle", None, 0, 1000.0, grid="g")
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    assert grid.fit_config(oracle_cell) is None
    results = _write(tmp_path / "r.jsonl", [old, oracle])
    assert done_cells(results, configs=configs) == {oracle_cell.key}
    assert done_cells(results) == {oracle_cell.key, fit_cell.key}  # no configs: not compared
    text = write_report(results, tmp_path / "rep", grids=[grid]).read_text()
    assert "## 6. Superseded results" in text
    assert "| `Hopper-v5/improved/epsilon/seed0` | 500.0 | reward_hidden [1024] -> [] |" \
        in text  # fmt: skip
    assert "- `Hopper-v5/improved/epsilon/seed0` (1M steps)" in text  # planned, not done
    _write(results, [old, oracle, current])
    assert done_cells(results, configs=configs) == {oracle_cell.key, fit_cell.key}
    text = write_report(results, tmp_path / "rep", grids=[grid]).read_text()
    assert "| 500.0 |" in text.split("## 6. Superseded")[1]  # still listed: every run counts
    assert "Hopper-v5/improved/epsilon/seed0" not in text.split("## 5.")[1].split("## 6.")[0]
    assert "900" in text.split("## 5.")[0]  # the current line is in the tables


def test_preset_noise_resolves_per_variant_and_action_space():
    grid = Grid(name="g", envs=["Pendulum-v1", "CartPole-v1"], variants=["improved", "drex"],
                noise=["preset"], seeds=[0], timesteps=64, demos={})  # fmt: skip
    assert [c.key for c in grid.cells()] == [
        "Pendulum-v1/improved/ou/seed0", "Pendulum-v1/drex/epsilon/seed0",
        # discrete actions: the fit falls back to epsilon-greedy, so the cell says so
        "CartPole-v1/improved/epsilon/seed0", "CartPole-v1/drex/epsilon/seed0",
    ]  # fmt: skip
    assert [grid.fit_config(c)["noise"] for c in grid.cells()] == ["ou"] + ["epsilon"] * 3


def test_offset_rule_added_later_reruns_only_the_cells_it_changes(tmp_path):
    """Lines fitted before the ``offset`` knob existed ran the floor rule: on Hopper,
    where the improved preset now fits the absorbing offset, they are superseded; on
    HalfCheetah, which never terminates, the fit resolves to the floor, so they count."""
    grid = Grid(name="g", envs=["HalfCheetah-v5", "Hopper-v5"], variants=["improved"],
                noise=["ou"], seeds=[0], timesteps=64,
                demos={"HalfCheetah-v5": "c.npz", "Hopper-v5": "h.npz"})  # fmt: skip
    cheetah, hopper = grid.cells()
    assert grid.fit_config(cheetah)["offset"] == "floor"
    assert grid.fit_config(hopper)["offset"] == "absorbing"
    rows = []
    for cell in (cheetah, hopper):
        row = _row(cell.env_id, "improved", "ou", 0, 100.0, grid="g")
        row["timesteps"] = 64
        row["fit"]["config"] = {k: v for k, v in grid.fit_config(cell).items() if k != "offset"}
        rows.append(row)
    results = _write(tmp_path / "r.jsonl", rows)
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    assert done_cells(results, configs=configs) == {cheetah.key}
    text = write_report(results, tmp_path / "rep", grids=[grid]).read_text()
    assert "offset floor -> absorbing" in text.split("## 6. Superseded")[1]
    # Without a planned grid for these cells, each line is compared with its preset's
    # defaults today: the same verdict.
    text = write_report(results, tmp_path / "rep", grids=[]).read_text()
    superseded = text.split("## 6. Superseded")[1]
    assert "Hopper-v5/improved/ou/seed0" in superseded and "HalfCheetah" not in superseded


def test_a_grid_keeps_the_best_policy_by_its_training_reward(tmp_path):
    """``select_every`` trains each cell with policy selection: the fingerprint changes
    (the plain grid's lines are not its results), the line holds both evaluations, and
    the report shows them side by side."""
    body = ('name = "s"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [0]\ntimesteps = 64\neval_episodes = 1\n")  # fmt: skip
    over = "[ppo_kwargs]\nn_steps = 32\nbatch_size = 32\n"
    plain = load_grid(_grid_file(tmp_path, body + over))
    grid = load_grid(_grid_file(tmp_path, "select_every = 32\nselect_episodes = 1\n" + body + over))
    cell = grid.cells()[0]
    assert (grid.select_every, grid.select_episodes) == (32, 1)
    assert (plain.select_every, plain.select_episodes) == (None, 5)
    assert grid.fingerprint(cell) != plain.fingerprint(cell)
    (line,) = run_grid(grid, tmp_path / "r.jsonl", workers=1, workdir=tmp_path / "runs")
    sel = line["train"]["selection"]
    assert [h["step"] for h in sel["history"]] == [32, 64] and sel["episodes"] == 1
    text = write_report([tmp_path / "r.jsonl"], tmp_path / "report", grids=[grid]).read_text()
    assert "## 6. The policy kept by its training reward" in text
    assert f"| `{cell.key}` | 64 |" in text
    with pytest.raises(ValueError, match="`select_episodes` in g.toml needs `select_every`"):
        load_grid(_grid_file(tmp_path, "select_episodes = 3\n" + body))
    with pytest.raises(ValueError, match="`select_every` in g.toml should be a positive"):
        load_grid(_grid_file(tmp_path, "select_every = 0\n" + body))


def test_a_grid_trains_ppo_with_seeds_offset_from_the_fits(tmp_path):
    """``ppo_seed_offset``: the same fits (fit seed = cell seed), PPO and its evaluation
    seeded at seed + offset; the fingerprint changes only when it is set, and the line
    records the PPO seed."""
    body = ('name = "p"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [3]\ntimesteps = 64\neval_episodes = 1\n"
            "[ppo_kwargs]\nn_steps = 32\nbatch_size = 32\n")  # fmt: skip
    plain = load_grid(_grid_file(tmp_path, body))
    grid = load_grid(_grid_file(tmp_path, "ppo_seed_offset = 100\n" + body))
    cell = grid.cells()[0]
    assert (plain.ppo_seed(cell), grid.ppo_seed(cell)) == (3, 103)
    assert grid.fingerprint(cell) != plain.fingerprint(cell)
    assert load_grid(_grid_file(tmp_path, body)).fingerprint(cell) == plain.fingerprint(cell)
    (line,) = run_grid(grid, tmp_path / "r.jsonl", workers=1, workdir=tmp_path / "runs")
    assert (line["seed"], line["ppo_seed"], line["train"]["seed"]) == (3, 103, 103)
    (again,) = run_grid(plain, tmp_path / "q.jsonl", workers=1, workdir=tmp_path / "runs")
    assert "ppo_seed" not in again and again["train"]["seed"] == 3
    with pytest.raises(ValueError, match="`ppo_seed_offset` in g.toml should be a non-negative"):
        load_grid(_grid_file(tmp_path, "ppo_seed_offset = -100\n" + body))


def _one_key_more(tmp_path, body: str, key: str, value: int, off: int):
    """The grid ``body`` with ``key = value`` added, in a file of its own (``_grid_file``
    rewrites g.toml), its file and first cell. The key is in the fingerprint, and its
    value ``off`` leaves the fingerprint of the grid without it."""
    plain = load_grid(_grid_file(tmp_path, body))
    grid_file = tmp_path / f"{key}.toml"
    grid_file.write_text(f"{key} = {value}\n" + body)
    grid = load_grid(grid_file)
    cell = grid.cells()[0]
    assert (getattr(plain, key), getattr(grid, key)) == (off, value)
    assert grid.fingerprint(cell) != plain.fingerprint(cell)
    again = load_grid(_grid_file(tmp_path, f"{key} = {off}\n" + body))
    assert again.fingerprint(cell) == plain.fingerprint(cell)
    return grid, grid_file, cell


def test_a_grid_cell_can_try_several_ppo_runs(tmp_path):
    """``ppo_tries``: K PPO runs a cell, the best-scoring kept (see train_policy); in the
    fingerprint only when more than 1; needs ``select_every``."""
    body = ('name = "p"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [3]\ntimesteps = 64\neval_episodes = 1\nselect_every = 32\n"
            "select_episodes = 1\n[ppo_kwargs]\nn_steps = 32\nbatch_size = 32\n")  # fmt: skip
    grid, grid_file, cell = _one_key_more(tmp_path, body, "ppo_tries", 2, off=1)
    assert main(["bench", str(grid_file), "-r", str(tmp_path / "r.jsonl"), "--workers", "1",
                 "--ppo-workers", "2", "--workdir", str(tmp_path / "runs")]) == 0  # fmt: skip
    (line,) = read_results([tmp_path / "r.jsonl"])
    tries = line["train"]["ppo_tries"]
    assert [t["seed"] for t in tries["tried"]] == [3, 1003] and line["train"]["seed"] == 3
    text = write_report([tmp_path / "r.jsonl"], tmp_path / "report", grids=[grid]).read_text()
    assert "PPO runs tried" in text
    kept = tries["kept_seed"]
    assert sum(f"| `{cell.key}` | {s} |" in text for s in (3, 1003)) == 2
    (kept_row,) = [x for x in text.splitlines() if x.endswith("| kept |")]
    assert kept_row.startswith(f"| `{cell.key}` | {kept} |")
    with pytest.raises(ValueError, match="`ppo_tries` in g.toml needs `select_every`"):
        load_grid(_grid_file(tmp_path, "ppo_tries = 2\n" + body.replace(
            "select_every = 32\nselect_episodes = 1\n", "")))  # fmt: skip
    with pytest.raises(ValueError, match="`ppo_tries` in g.toml should be a positive"):
        load_grid(_grid_file(tmp_path, "ppo_tries = 0\n" + body))
    with pytest.raises(ValueError, match="`ppo_workers` should be a positive integer"):
        run_grid(grid, tmp_path / "q.jsonl", workdir=tmp_path / "runs", ppo_workers=0)


def test_a_grid_can_rescore_the_kept_policies(tmp_path):
    """``rescore_episodes``: each run's kept policy scored again on other starts, which
    the tries compare; in the fingerprint only when set; needs ``select_every``."""
    body = ('name = "r"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [3]\ntimesteps = 64\neval_episodes = 1\nselect_every = 32\n"
            "select_episodes = 1\nppo_tries = 2\n[ppo_kwargs]\nn_steps = 32\n"
            "batch_size = 32\n")  # fmt: skip
    grid, _, cell = _one_key_more(tmp_path, body, "rescore_episodes", 2, off=0)
    (line,) = run_grid(grid, tmp_path / "r.jsonl", workers=1, workdir=tmp_path / "runs")
    tried = line["train"]["ppo_tries"]["tried"]
    assert line["train"]["selection"]["rescore"]["episodes"] == 2
    text = write_report([tmp_path / "r.jsonl"], tmp_path / "report", grids=[grid]).read_text()
    assert "| rescore (other starts) |" in text
    for t in tried:
        assert f"| `{cell.key}` | {t['seed']} | {t['score']:.1f} | {t['rescore']:.1f} |" in text
    with pytest.raises(ValueError, match="`rescore_episodes` in g.toml needs `select_every`"):
        load_grid(_grid_file(tmp_path, "rescore_episodes = 2\n" + body.replace(
            "select_every = 32\nselect_episodes = 1\nppo_tries = 2\n", "")))  # fmt: skip
    with pytest.raises(ValueError, match="`rescore_episodes` in g.toml should be a non-negative"):
        load_grid(_grid_file(tmp_path, "rescore_episodes = -1\n" + body))


def test_a_results_file_that_is_not_utf8_is_named(tmp_path):
    bad = tmp_path / "r.jsonl"
    bad.write_bytes(b'{"cell": "\xff\xfe"}\n')
    with pytest.raises(ValueError, match=r"results file '.*r.jsonl' should be UTF-8 JSON lines"):
        read_results([bad])
