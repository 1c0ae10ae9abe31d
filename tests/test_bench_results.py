"""Tests of a grid's results file (gym_drex/bench/results.py), and of the committed
results: rows of 1.0, with paths relative to the repository, that the grids resume
from (old rows upgraded by benchmarks/results_io.py, which the library never imports)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from gym_drex.bench.grid_file import load_grid
from gym_drex.bench.results import (
    config_matches,
    done_cells,
    read_results,
    record_path,
    repository_root,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
BENCH = REPO_ROOT / "benchmarks"
RESULTS = BENCH / "results"


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_done_cells_needs_the_budget_the_fingerprint_and_the_fit_config(tmp_path):
    config = {"preset": "improved", "seed": 0, "still_pose": False}
    rows = [{"cell": "E/improved/ou/seed0", "timesteps": 64, "fingerprint": "a",
             "fit": {"config": config}},
            {"cell": "E/oracle/-/seed0", "timesteps": 64, "fingerprint": "b", "fit": None}]
    p = tmp_path / "r.jsonl"
    p.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"cell": "E/dre')  # torn
    both = {"E/improved/ou/seed0", "E/oracle/-/seed0"}
    prints = {"E/improved/ou/seed0": "a", "E/oracle/-/seed0": "b"}
    configs = {"E/improved/ou/seed0": config, "E/oracle/-/seed0": None}
    assert done_cells(p) == done_cells(p, timesteps=64, fingerprints=prints, configs=configs)
    assert done_cells(p) == both and done_cells(p, timesteps=128) == set()
    assert done_cells(p, fingerprints={**prints, "E/oracle/-/seed0": "c"}) == {
        "E/improved/ou/seed0"}  # fmt: skip
    other = {**configs, "E/improved/ou/seed0": {**config, "still_pose": True}}
    assert done_cells(p, configs=other) == {"E/oracle/-/seed0"}
    assert done_cells(tmp_path / "missing.jsonl") == set()


def test_a_line_matches_a_config_only_with_every_field_equal():
    row = {"fit": {"config": {"seed": 0, "offset": "floor"}}}
    assert config_matches(row, {"seed": 0, "offset": "floor"})
    assert config_matches({"fit": None}, None)  # an oracle line
    assert not config_matches(row, {"seed": 0, "offset": "lifted"})
    assert not config_matches(row, {"seed": 0, "offset": "floor", "still_pose": False})
    assert not config_matches({"fit": {"times_s": {}}}, {"seed": 0})  # no config recorded


def test_a_results_file_that_is_not_utf8_is_named(tmp_path):
    bad = tmp_path / "r.jsonl"
    bad.write_bytes(b'{"cell": "\xff\xfe"}\n')
    with pytest.raises(ValueError, match=r"results file '.*r.jsonl' should be UTF-8 JSON lines"):
        read_results([bad])


def test_paths_are_recorded_relative_to_the_repository(tmp_path):
    (tmp_path / "repo" / ".git").mkdir(parents=True)
    grids = tmp_path / "repo" / "benchmarks" / "grids"
    grids.mkdir(parents=True)
    assert repository_root(grids) == tmp_path / "repo"
    assert record_path(tmp_path / "repo" / "runs" / "m", repository_root(grids)) == "runs/m"
    assert record_path(tmp_path / "elsewhere", tmp_path / "repo") == str(tmp_path / "elsewhere")


def test_committed_rows_record_no_machine_paths():
    for path in sorted(RESULTS.glob("*.json*")):
        text = path.read_text()
        assert '"/work/' not in text and '"/home/' not in text, path.name


# The committed results of the grids 1.0 reruns, with their rows as 1.0 reads them.
KEPT = ["table2", "table2_sb3", "table2_drex_released", "table2_drex_released_sb3",
        "hopper_still_sb3", "halfcheetah_still", "hopper_still_lifted_rescore_sb3_fresh",
        "hopper_recipe_sb3_fresh2", "walker2d_offset_floor", "walker2d_offset_lifted",
        "walker2d_still"]  # fmt: skip


@pytest.mark.parametrize("name", KEPT)
def test_a_grid_resumes_from_its_committed_results(name):
    """The rows a 0.1.0 grid wrote that 1.0's grid runs the same way were upgraded: the
    grid takes them as done, so rerunning it adds only what 1.0 runs otherwise."""
    grid = load_grid(BENCH / "grids" / f"{name}.toml", check_envs=False)
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    done = done_cells(RESULTS / f"{name}.jsonl", timesteps=grid.timesteps, fingerprints=prints,
                      configs=configs)  # fmt: skip
    todo = {c.key for c in grid.cells()} - done
    # Table 2's baseline cells ran the earlier drex preset: table2_drex_released reran them.
    expected = {c.key for c in grid.cells() if c.variant == "drex"} if name in (
        "table2", "table2_sb3") else set()
    assert todo == expected


def _results_io():
    sys.path.insert(0, str(BENCH))
    try:
        import results_io
    finally:
        sys.path.remove(str(BENCH))
    return results_io


def test_results_io_upgrades_a_0_1_row_once_and_only_what_1_0_runs():
    rio = _results_io()
    grid = load_grid(BENCH / "grids" / "hopper_recipe_sb3_fresh2.toml", check_envs=False)
    row = _rows(RESULTS / "hopper_recipe_sb3_fresh2.jsonl")[0]
    assert row["upgraded"]["from"] == "gym-drex 0.1.0"
    assert rio.upgrade_row(row, grid) == row  # idempotent: upgraded from what it keeps
    old = {**row, "fit": {**row["fit"], "config": row["upgraded"]["fit_config"]},
           "fingerprint": row["upgraded"]["fingerprint"]}  # fmt: skip
    del old["upgraded"]
    assert not config_matches(old, grid.fit_config(grid.cells()[0]))  # 0.1.0: not read
    assert rio.upgrade_row(old, grid) == row
    # What 1.0 does not run stays a 0.1.0 row: averaged fits, another selection.
    fits5 = {**old, "fit": {**old["fit"], "config": {**old["fit"]["config"], "n_fits": 5}}}
    assert rio.upgrade_row(fits5, grid) is None
    select = json.loads(json.dumps(old))
    select["train"]["selection"]["every"] = 25_000
    assert rio.upgrade_row(select, grid) is None


def test_the_library_reads_no_old_rows_and_imports_no_benchmark_code():
    import ast

    for path in (REPO_ROOT / "gym_drex").rglob("*.py"):
        tree = ast.parse(path.read_text())
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not any("results_io" in x or "benchmarks" in x for x in names), path
        assert "LEGACY_KNOBS" not in path.read_text(), path
