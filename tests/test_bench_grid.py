"""Tests of the benchmark grid: its file (gym_drex/bench/grid_file.py), its runner on
both executors (gym_drex/bench/grid.py) and the ``gym-drex bench`` verb."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from gym_drex.bench.grid import Cell, Grid, done_cells, load_grid, read_results, run_grid
from gym_drex.cli import main

pytest.importorskip("torch")

REPO_ROOT = Path(__file__).resolve().parents[1]
GRIDS = REPO_ROOT / "benchmarks" / "grids"
TINY = GRIDS / "tiny.toml"
DEMOS = REPO_ROOT / "tests" / "data" / "pendulum_demos.npz"


def _grids() -> dict[str, Grid]:
    return {p.stem: load_grid(p) for p in sorted(GRIDS.glob("*.toml"))}


def _keys(grid: Grid, variant: str | None = None, env: str | None = None) -> set[str]:
    return {c.key for c in grid.cells() if variant in (None, c.variant)
            and env in (None, c.env_id)}  # fmt: skip


# --------------------------------------------------------------------------- grid files
def test_the_committed_grids_are_what_1_0_reruns():
    g = _grids()
    assert sorted(g) == [
        "halfcheetah_default_fresh", "halfcheetah_still", "hopper_recipe_sb3_fresh2",
        "hopper_still_lifted_rescore_sb3_fresh", "hopper_still_sb3", "table2",
        "table2_drex_released", "table2_drex_released_sb3", "table2_sb3", "table3", "tiny",
        "walker2d_baseline_fresh", "walker2d_default_fresh", "walker2d_offset_floor",
        "walker2d_offset_lifted", "walker2d_still"]  # fmt: skip
    assert [c.key for c in g["tiny"].cells()] == [
        "Pendulum-v1/improved/epsilon/seed0", "Pendulum-v1/oracle/-/seed0"]
    t2, t3, sb3 = g["table2"], g["table3"], g["table2_sb3"]
    # Table 2: 2 envs x (improved, drex, oracle) x 5 seeds, each at its preset's noise.
    assert len(t2.cells()) == 30 and t2.timesteps == 1_000_000 and t2.ppo == "zoo"
    assert {(c.variant, c.noise) for c in t2.cells()} == {
        ("improved", "ou"), ("drex", "epsilon"), ("oracle", None)}
    # Table 3 adds the other noise types; its ou cells are Table 2's.
    assert len(t3.cells()) == 12 and {c.noise for c in t3.cells()} == {"gaussian", "epsilon"}
    assert not _keys(t2) & _keys(t3)
    # Table 2's Hopper rows with SB3's default PPO: same cells, other PPO settings.
    assert sb3.ppo == "sb3" and _keys(sb3) == _keys(t2, env="Hopper-v5")
    # The drex preset is D-REX's released code now: those grids are Table 2's drex cells.
    for name, like in (("table2_drex_released", t2), ("table2_drex_released_sb3", sb3)):
        rel = g[name]
        assert rel.fit == {} and rel.ppo == like.ppo and _keys(rel) == _keys(like, "drex")
        for c in rel.cells():
            assert rel.fit_config(c) == like.fit_config(c)
            assert rel.fingerprint(c) == like.fingerprint(c)
    # The still-pose prior: the preset's cells with one field changed.
    for name, like, env in (("hopper_still_sb3", sb3, "Hopper-v5"),
                            ("halfcheetah_still", t2, "HalfCheetah-v5"),
                            ("walker2d_still", g["walker2d_offset_floor"], "Walker2d-v5")):
        still = g[name]
        assert still.fit == {"still_pose": True} and still.ppo == like.ppo
        for c in still.cells():
            other = Grid(**{**like.__dict__, "seeds": still.seeds})
            assert still.fit_config(c) == {**other.fit_config(c), "still_pose": True}
        assert _keys(still) == _keys(Grid(**{**like.__dict__, "seeds": still.seeds}),
                                     "improved", env)  # fmt: skip
    floor, lift = g["walker2d_offset_floor"], g["walker2d_offset_lifted"]
    assert floor.fit == {} and lift.fit == {"offset": "lifted"} and _keys(floor) == _keys(lift)
    for c in lift.cells():
        assert lift.fit_config(c) == {**floor.fit_config(c), "offset": "lifted"}


def test_the_hopper_recipe_grids_are_the_recipe_on_fresh_seeds():
    """`fit --still-pose --offset lifted`, then `train --ppo sb3 --ppo-tries 2`, on fit
    seeds no other Hopper grid uses (PPO tries' seeds s + 1000 included)."""
    g = _grids()
    recipe = [g["hopper_still_lifted_rescore_sb3_fresh"], g["hopper_recipe_sb3_fresh2"]]
    for grid in recipe:
        assert (grid.fit, grid.ppo, grid.ppo_tries) == (
            {"still_pose": True, "offset": "lifted"}, "sb3", 2)
        assert (grid.timesteps, grid.eval_episodes) == (1_000_000, 10)
    assert recipe[0].seeds == list(range(45, 55)) and recipe[1].seeds == list(range(55, 65))
    hopper = [x for x in g.values() if "Hopper-v5" in x.envs]
    for grid in recipe:
        used = {s + 1000 * i for x in hopper if x.name != grid.name
                for s in x.seeds for i in range(x.ppo_tries)}  # fmt: skip
        assert not set(grid.seeds) & used, grid.name


def _grid_file(tmp_path, body: str, name: str = "g.toml"):
    p = tmp_path / name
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
        ("select_every = 5\n" + BASE, r"unknown key\(s\) \['select_every'\]"),
        (BASE.replace("seeds = [0]\n", ""), "`seeds` is missing"),
        (BASE.replace("timesteps = 128\n", ""), "`timesteps` is missing"),
        (BASE.replace('"improved", "oracle"', '"improved", "gail"'), r"Received \['gail'\]"),
        (BASE.replace("timesteps = 128", "timesteps = 0"), "`timesteps` .* positive integer"),
        (BASE.replace("timesteps = 128", 'timesteps = "1M"'), "`timesteps` .* positive integer"),
        ("ppo_tries = 0\n" + BASE, "`ppo_tries` in g.toml should be a positive integer"),
        (BASE.replace("seeds = [0]", 'seeds = ["a"]'), "`seeds` .* list of integers"),
        (BASE.replace('envs = ["Pendulum-v1"]', 'envs = "Pendulum-v1"'), "`envs` .* list"),
        (BASE.replace("seeds = [0]", 'seeds = [0]\nnoise = ["pink"]'), "`noise` .* among"),
        (BASE + "[fit]\nhorizon = 60\nbogus_knob = 1\n",
         r"\[fit\] in g.toml: unknown FitConfig field `bogus_knob`"),
        (BASE + "[fit]\nn_fits = 5\n", r"unknown FitConfig field `n_fits`"),
        (BASE + "[fit]\nnoise_levels = 1\n", "`noise_levels` should be at least 2"),
        (BASE + "[fit]\nseed = 3\n", "`seed` cannot be set in \\[fit\\]"),
        (BASE + '[fit]\npreset = "drex"\n', "`preset` cannot be set in \\[fit\\]"),
        ('ppo = "td3"\n' + BASE, r"`ppo` in g.toml should be one of \('zoo', 'sb3'\)"),
        (BASE.replace(DEMOS.as_posix(), "nowhere.npz"), "demos for Pendulum-v1 .* do not exist"),
        (BASE.split("[demos]")[0], r"\[demos\] in g.toml has no entry for 'Pendulum-v1'"),
        ("envs = [", "not valid TOML"),
        ("seed = [0]\n" + BASE, r"unknown key\(s\) \['seed'\] .*did you mean `seeds`"),
        (BASE + "[fit]\nn_pair = 3\n", r"field `n_pair` \(did you mean `n_pairs`\?\); known: \["),
        (BASE.replace("seeds = [0]", "seeds = [0, 1, 0]"), r"`seeds` .* not repeat .* \[0\]"),
        (BASE.replace('"improved", "oracle"', '"oracle", "oracle"'), r"`variants` .* not repeat"),
        (BASE.replace("Pendulum-v1", "Pendulm-v1"), r"`envs` in g.toml: 'Pendulm-v1' cannot"),
        (BASE.replace('envs = ["Pendulum-v1"]', 'envs = ["CartPole-v1"]').replace(
            '"Pendulum-v1" =', '"CartPole-v1" ='), r"\[demos\] 'CartPole-v1' .* does not fit"),
        ("name = 5\n" + BASE.replace('name = "g"\n', ""), r"`name` in g.toml should be"),
    ],
)
@pytest.mark.filterwarnings("ignore:`env_id` in .* but the env checked against")  # CartPole case
def test_load_grid_errors(tmp_path, body, match):
    with pytest.raises(ValueError, match=match):
        load_grid(_grid_file(tmp_path, body))


def test_load_grid_checks_noise_against_the_actions(tmp_path):
    body = BASE.replace("Pendulum-v1", "CartPole-v1").replace("seeds = [0]", 'seeds = [0]\n'
                                                              'noise = ["gaussian", "preset"]')
    with pytest.raises(ValueError, match=r"\['gaussian'\] need a Box action space, and "
                                         r"CartPole-v1 has Discrete actions"):
        load_grid(_grid_file(tmp_path, body))
    with pytest.raises(FileNotFoundError, match=r"grid file '.*nope.toml' does not exist"):
        load_grid(tmp_path / "nope.toml")


def test_the_fingerprint_covers_ppo_settings_tries_and_demos(tmp_path):
    """What a cell's result depends on besides its key, budget and fit config."""
    zoo = load_grid(_grid_file(tmp_path, BASE))
    same = load_grid(_grid_file(tmp_path, 'ppo = "zoo"\n' + BASE))
    sb3 = load_grid(_grid_file(tmp_path, 'ppo = "sb3"\n' + BASE))
    tries = load_grid(_grid_file(tmp_path, "ppo_tries = 2\n" + BASE))
    fit = load_grid(_grid_file(tmp_path, BASE + "[fit]\nstill_pose = true\n"))
    for cell in zoo.cells():
        assert zoo.fingerprint(cell) == same.fingerprint(cell) == fit.fingerprint(cell)
        assert len({zoo.fingerprint(cell), sb3.fingerprint(cell), tries.fingerprint(cell)}) == 3
    # The fit side is compared through the recorded config instead.
    improved = zoo.cells()[0]
    assert fit.fit_config(improved) == {**zoo.fit_config(improved), "still_pose": True}
    demos = tmp_path / "d.npz"
    shutil.copy(DEMOS, demos)
    moved = Grid(**{**zoo.__dict__, "demos": {"Pendulum-v1": str(demos)}})
    assert moved.fingerprint(improved) == zoo.fingerprint(improved)  # same bytes
    demos.write_bytes(b"other")
    assert moved.fingerprint(improved) != zoo.fingerprint(improved)


def test_load_grid_oracle_only_needs_no_demos(tmp_path):
    body = BASE.split("[demos]")[0].replace('"improved", "oracle"', '"oracle"')
    grid = load_grid(_grid_file(tmp_path, body))
    assert [c.key for c in grid.cells()] == ["Pendulum-v1/oracle/-/seed0"]


def test_cells_are_seed_major():
    grid = load_grid(TINY)
    grid = Grid(**{**grid.__dict__, "seeds": [0, 1], "noise": ["epsilon", "ou"]})
    assert [(c.seed, c.variant, c.noise) for c in grid.cells()] == [
        (0, "improved", "epsilon"), (0, "improved", "ou"), (0, "oracle", None),
        (1, "improved", "epsilon"), (1, "improved", "ou"), (1, "oracle", None),
    ]  # fmt: skip


def test_preset_noise_resolves_per_variant_and_action_space():
    grid = Grid(name="g", envs=["Pendulum-v1", "CartPole-v1"], variants=["improved", "drex"],
                noise=["preset"], seeds=[0], timesteps=64, demos={})  # fmt: skip
    assert [c.key for c in grid.cells()] == [
        "Pendulum-v1/improved/ou/seed0", "Pendulum-v1/drex/epsilon/seed0",
        # discrete actions: the fit falls back to epsilon-greedy, so the cell says so
        "CartPole-v1/improved/epsilon/seed0", "CartPole-v1/drex/epsilon/seed0",
    ]  # fmt: skip
    assert [grid.fit_config(c)["noise"] for c in grid.cells()] == ["ou"] + ["epsilon"] * 3


def test_the_fit_config_is_what_the_fit_records():
    """The offset rule resolves per env as the fit does: absorbing where rollouts pass a
    termination, the floor where none can; the drex preset has none."""
    grid = Grid(name="g", envs=["HalfCheetah-v5", "Hopper-v5"], variants=["improved", "drex"],
                noise=["preset"], seeds=[0], timesteps=64, demos={})  # fmt: skip
    got = {(c.env_id, c.variant): grid.fit_config(c)["offset"] for c in grid.cells()}
    assert got == {("HalfCheetah-v5", "improved"): "floor", ("Hopper-v5", "improved"): "absorbing",
                   ("HalfCheetah-v5", "drex"): None, ("Hopper-v5", "drex"): None}  # fmt: skip
    assert grid.fit_config(Cell("Hopper-v5", "oracle", None, 0)) is None


# --------------------------------------------------------------------------- running
def _check_line(line: dict, cell: Cell, timesteps: int):
    assert line["cell"] == cell.key and line["grid"] == "tiny"
    assert (line["env_id"], line["variant"], line["noise"], line["seed"]) == (
        cell.env_id, cell.variant, cell.noise, cell.seed)  # fmt: skip
    assert line["timesteps"] == timesteps
    ev = line["train"]["eval"]
    assert ev["episodes"] == 2 and len(ev["true_returns"]) == 2
    assert ev["true_mean"] == pytest.approx(sum(ev["true_returns"]) / 2)
    assert line["train"]["ppo"]["source"].startswith("rl-zoo3 2.9.2 hyperparams/ppo.yml")
    assert line["wall_s"] > 0 and line["host"]["cpus"] >= 1
    if cell.variant == "oracle":
        assert line["fit"] is None and ev["learned_returns"] is None
    else:
        fit = line["fit"]
        assert set(fit["pair_accuracy"]) == {"train", "val"}
        assert fit["times_s"]["total"] > 0 and len(fit["demo_returns"]) >= 1
        assert fit["idle"]["zero_action_steps"] >= 1 and fit["config"]["preset"] == "improved"
        assert len(ev["learned_returns"]) == 2
        assert line["train"]["reward_model"] == fit["model_dir"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny grid, run once on the local executor (two spawned workers), from a copy
    in a repository of its own, with its models in that repository."""
    repo = tmp_path_factory.mktemp("tiny")
    (repo / ".git").mkdir()
    grid_file = repo / "grids" / "tiny.toml"
    grid_file.parent.mkdir()
    grid_file.write_text(TINY.read_text().replace("../../tests/data/pendulum_demos.npz",
                                                  DEMOS.as_posix()))  # fmt: skip
    grid, results = load_grid(grid_file), repo / "results.jsonl"
    logs: list[str] = []
    t0 = time.perf_counter()
    lines = run_grid(grid, results, workers=2, workdir=repo / "runs", log=logs.append)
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
    # Paths are recorded relative to the grid file's repository.
    fitted = by_key["Pendulum-v1/improved/epsilon/seed0"]
    assert fitted["fit"]["model_dir"] == "runs/models/Pendulum-v1__improved__epsilon__seed0"
    assert (Path(grid.root).parent / fitted["fit"]["model_dir"] / "model.onnx").is_file()


def test_rerun_skips_done_cells(tiny_run, tmp_path):
    grid, results, _, _, _ = tiny_run
    before = results.read_bytes()
    logs: list[str] = []
    assert run_grid(grid, results, workdir=tmp_path / "runs", log=logs.append) == []
    assert logs == ["0 of 2 cells to run"]
    assert results.read_bytes() == before


def test_changed_settings_are_not_done(tiny_run):
    """Lines run with another budget, PPO settings or fit config do not count."""
    grid, results, _, _, _ = tiny_run
    keys = {c.key for c in grid.cells()}
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    assert done_cells(results, timesteps=grid.timesteps, fingerprints=prints,
                      configs=configs) == keys  # fmt: skip
    assert done_cells(results, timesteps=2 * grid.timesteps) == set()
    sb3 = Grid(**{**grid.__dict__, "ppo": "sb3"})
    prints = {c.key: sb3.fingerprint(c) for c in sb3.cells()}
    assert done_cells(results, fingerprints=prints) == set()
    still = Grid(**{**grid.__dict__, "fit": {**grid.fit, "still_pose": True}})
    configs = {c.key: still.fit_config(c) for c in still.cells()}
    assert done_cells(results, configs=configs) == {"Pendulum-v1/oracle/-/seed0"}


def test_a_torn_last_line_is_not_done_and_the_next_line_starts_fresh(tiny_run, tmp_path):
    """A stop in the middle of the last write: that cell is not done (a rerun runs it
    again), and the next line starts on a line of its own instead of being glued to
    the torn one."""
    from gym_drex.bench.results import append_line

    grid, results, _, _, _ = tiny_run
    copy = tmp_path / "results.jsonl"
    rows = results.read_text().splitlines()
    oracle = next(i for i, s in enumerate(rows) if "/oracle/" in s)
    kept = [s for i, s in enumerate(rows) if i != oracle]
    torn = rows[oracle][: len(rows[oracle]) // 2]  # no newline: cut mid-write
    copy.write_text("\n".join(kept) + "\n" + torn)
    assert done_cells(copy) == {"Pendulum-v1/improved/epsilon/seed0"}
    append_line(copy, json.loads(rows[oracle]))
    text = copy.read_text().splitlines()
    assert text[-2] == torn and text[-1] == rows[oracle]
    assert done_cells(copy) == {c.key for c in grid.cells()}
    assert len(read_results([copy])) == 2


def test_a_grid_cell_can_try_several_ppo_runs(tmp_path):
    """``ppo_tries = 2``: two PPO runs a cell, the one whose kept policy rescores best
    kept (side by side with ``ppo_workers``, as train_policy's tests check)."""
    body = ('name = "p"\nenvs = ["Pendulum-v1"]\nvariants = ["oracle"]\nppo = "sb3"\n'
            "seeds = [3]\ntimesteps = 64\neval_episodes = 1\nppo_tries = 2\n")  # fmt: skip
    grid = Grid(**{**load_grid(_grid_file(tmp_path, body)).__dict__,
                   "ppo_kwargs": {"n_steps": 64, "batch_size": 64, "n_epochs": 1}})
    (line,) = run_grid(grid, tmp_path / "r.jsonl", workers=1, workdir=tmp_path / "runs")
    tries = line["train"]["ppo_tries"]
    assert [t["seed"] for t in tries["tried"]] == [3, 1003] and line["train"]["seed"] == 3
    assert line["train"]["selection"]["rescore"]["episodes"] == 10
    assert line["ppo_kwargs"] == grid.ppo_kwargs  # Python only: recorded where set
    with pytest.raises(ValueError, match="`ppo_workers` should be a positive integer"):
        run_grid(grid, tmp_path / "q.jsonl", workdir=tmp_path / "runs", ppo_workers=0)


def test_a_failed_cell_does_not_stop_the_others(tmp_path):
    body = (
        'name = "f"\nenvs = ["NoSuchEnv-v0", "Pendulum-v1"]\nvariants = ["oracle"]\n'
        'ppo = "sb3"\nseeds = [0]\ntimesteps = 64\neval_episodes = 1\n'
    )
    # load_grid would refuse the env at once; skip its checks to fail one cell at run time
    grid = load_grid(_grid_file(tmp_path, body), check_envs=False)
    grid = Grid(**{**grid.__dict__, "ppo_kwargs": {"n_steps": 64, "batch_size": 64}})
    results = tmp_path / "r.jsonl"
    logs: list[str] = []
    with pytest.raises(RuntimeError, match=r"1 of 2 cells failed \(NoSuchEnv-v0/oracle/-/seed0\)"):
        run_grid(grid, results, workers=1, workdir=tmp_path / "runs", log=logs.append)
    assert done_cells(results) == {"Pendulum-v1/oracle/-/seed0"}
    assert any(m.startswith("FAILED NoSuchEnv-v0/oracle/-/seed0: ") for m in logs)


PARENT = """
import concurrent.futures as cf, multiprocessing as mp, os, time
from gym_drex.bench import _workers

if __name__ == "__main__":
    pool = cf.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                  initializer=_workers.init_local_worker,
                                  initargs=(os.getpid(),))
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
    fitted = by_key["Pendulum-v1/improved/epsilon/seed0"]["fit"]["model_dir"]
    assert Path(fitted).is_absolute() and Path(fitted).is_dir()  # outside the repository
    assert done_cells(results) == set(by_key)
    # A rerun is a no-op and does not even need Ray to start.
    assert run_grid(grid, results, executor="ray", workdir=tmp_path / "runs") == []


def test_cli_bench_tiny_is_resumable(tiny_run, tmp_path, capsys):
    """``gym-drex bench GRID -r RESULTS`` on a finished grid: nothing to do."""
    grid, results, _, _, _ = tiny_run
    copy = tmp_path / "r.jsonl"
    copy.write_bytes(results.read_bytes())
    grid_file = Path(grid.root) / "tiny.toml"
    assert main(["bench", str(grid_file), "-r", str(copy), "--workdir",
                 str(tmp_path / "runs")]) == 0  # fmt: skip
    assert "0 cells finished" in capsys.readouterr().out
    assert main(["bench"]) == 1  # neither a grid nor --report
    assert "GRID is required unless --report is given" in capsys.readouterr().err
    assert main(["bench", str(TINY), "-r", str(tmp_path)]) == 1  # a folder, not a file
    assert "--results should be a JSONL file to append to" in capsys.readouterr().err


def test_the_progress_line_leads_with_the_kept_policy():
    """With PPO tries, a cell's line gives the kept policy's return, then the final's."""
    from gym_drex.bench.grid import _done_message

    line = {"cell": "Hopper-v5/improved/ou/seed3", "wall_s": 910.0,
            "train": {"eval": {"true_mean": 1834.5}}}  # fmt: skip
    assert _done_message(line).endswith(": true return 1834.5")
    line["train"]["eval_selected"] = {"true_mean": 3281.6}
    assert _done_message(line) == ("done Hopper-v5/improved/ou/seed3 in 910.0 s: "
                                   "true return 3281.6 (kept), 1834.5 (final)")  # fmt: skip
