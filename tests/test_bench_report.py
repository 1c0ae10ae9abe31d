"""Tests of the benchmark report (gym_drex/bench/report.py and _report_sections.py) and
``gym-drex bench --report``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gym_drex.bench.grid_file import Cell, Grid, load_grid
from gym_drex.bench.report import PAPER_TABLE2, write_report
from gym_drex.cli import main

REPO_ROOT = Path(__file__).resolve().parents[1]
GRIDS = REPO_ROOT / "benchmarks" / "grids"
TINY = GRIDS / "tiny.toml"


def _row(env, variant, noise, seed, score, *, grid="table2", steps=1_000_000,
         demo=(700.0, 800.0), node="vm", like: Grid | None = None):  # fmt: skip
    """A finished cell's line, fitted (but for the oracle) with its preset's config, and
    with ``like``'s fingerprint where given (the grid that plans it)."""
    cell = Cell(env, variant, noise, seed)
    plain = Grid(name=grid, envs=[env], variants=[variant], noise=[], seeds=[seed],
                 timesteps=steps, demos={})  # fmt: skip
    fit = None
    if variant != "oracle":
        fit = {"times_s": {"bc": 6.0, "rollouts": 60.0, "reward": 110.0, "export": 4.0,
                           "total": 180.0},
               "pair_accuracy": {"train": 0.91, "val": 0.88}, "pearson": 0.975,
               "spearman": 0.962, "demo_returns": list(demo),
               "config": (like or plain).fit_config(cell)}  # fmt: skip
    return {
        "cell": cell.key, "grid": grid, "env_id": env,
        "variant": variant, "noise": noise, "seed": seed, "timesteps": steps, "fit": fit,
        **({"fingerprint": like.fingerprint(cell)} if like is not None else {}),
        "train": {"eval": {"episodes": 10, "true_mean": float(score),
                           "true_returns": [float(score)] * 10,
                           "learned_returns": None if fit is None else [42.0] * 10},
                  "times_s": {"train": 720.0, "eval": 6.0}, "steps_per_s": 1388.9,
                  "ppo": {"source": f"rl-zoo3 2.9.2 hyperparams/ppo.yml [{env[:-1]}4]"},
                  "versions": {"gym_drex": "1.0.0"}},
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
    rows += [_row(hc, "improved", n, s, 500 + s) for n in ("gaussian", "epsilon")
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
    t2 = load_grid(grids / "table2.toml", check_envs=False)
    rows = [_row("Hopper-v5", "improved", "ou", s, 900 + s, demo=(1000, 1040), like=t2)
            for s in range(2)]  # fmt: skip
    results = _write(results_dir / "table2.jsonl", rows)
    text = write_report(results, tmp_path / "out").read_text()  # grids found in ../grids/
    assert "Superseded" not in text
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


def test_report_errors(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="results file not found"):
        write_report([tmp_path / "nope.jsonl"])
    with pytest.raises(ValueError, match="at least one results file"):
        write_report([])
    zoo = _row("Hopper-v5", "oracle", None, 0, 1000.0)
    sb3 = {**_row("Hopper-v5", "oracle", None, 0, 3000.0, grid="s"), "ppo": "sb3"}
    mixed = _write(tmp_path / "m.jsonl", [zoo, sb3])
    with pytest.raises(ValueError, match=r"mix PPO settings \(sb3, zoo\)"):
        write_report([mixed], grids=[])
    empty = _write(tmp_path / "e.jsonl", [{"foo": 1}])
    with pytest.raises(ValueError, match=r"e.jsonl` should hold finished cell lines of "
                                         r"gym-drex bench; none was found"):
        write_report([empty])
    assert main(["bench", "--report", str(empty)]) == 1
    assert main(["bench", "--report", str(tmp_path / "missing.jsonl")]) == 1
    grid_file = tmp_path / "g.toml"
    grid_file.write_text("colour = 1\n" + TINY.read_text())
    text = write_report([_write(tmp_path / "g.jsonl", [
        _row("Pendulum-v1", "oracle", None, 0, -150.0, grid="g", steps=128)])]).read_text()
    assert "Planned cells unknown for `g`: `" in text and "unknown key(s) ['colour']" in text
    capsys.readouterr()
    assert main(["bench", "--report", str(tmp_path / "g.jsonl"), str(grid_file)]) == 1
    assert "--report takes results JSONL files; " in capsys.readouterr().err


def test_cli_report(tmp_path, capsys):
    tiny = load_grid(TINY)
    results = _write(tmp_path / "r.jsonl", [
        _row("Pendulum-v1", "oracle", None, 0, -1400.0, grid="tiny", steps=256, like=tiny)])
    assert main(["bench", str(TINY), "--report", str(results),
                 "--report-dir", str(tmp_path / "out")]) == 0  # fmt: skip
    out = tmp_path / "out" / "REPORT-tiny.md"
    assert f"wrote {out}" in capsys.readouterr().out
    text = out.read_text()
    assert "1 of 2 planned cells have no result yet" in text  # planned from GRID
    assert "- `Pendulum-v1/improved/epsilon/seed0` (256 steps)" in text


def test_report_shows_only_the_lines_the_grid_takes_as_done(tmp_path):
    """A line of another fingerprint (other grid settings), of another fit config or of
    a seed the grid no longer plans stays out of the tables, listed as superseded with
    the reason, even once the cell has a current line."""
    tiny = load_grid(TINY)
    improved, oracle = tiny.cells()
    now = tiny.fingerprint(oracle)
    stale = _row("Pendulum-v1", "improved", "epsilon", 0, -777.0, grid="tiny", steps=256,
                 like=tiny)  # fmt: skip
    stale["fit"]["config"] = {**stale["fit"]["config"], "still_pose": True}
    old = _row("Pendulum-v1", "improved", "epsilon", 0, -888.0, grid="tiny", steps=256,
               like=tiny)  # fmt: skip
    del old["fit"]["config"]["preset"]  # a row of an earlier version
    rows = [_row("Pendulum-v1", "oracle", None, 0, -150.0, grid="tiny", steps=256, like=tiny),
            {**_row("Pendulum-v1", "oracle", None, 0, -999.0, grid="tiny", steps=256),
             "fingerprint": "0" * 16},  # later, but run with other settings
            _row("Pendulum-v1", "oracle", None, 7, -5.0, grid="tiny", steps=256, like=tiny),
            stale, old,
            _row("Pendulum-v1", "improved", "epsilon", 0, -300.0, grid="tiny", steps=256,
                 like=tiny)]  # fmt: skip
    text = write_report([_write(tmp_path / "tiny.jsonl", rows)], grids=[TINY]).read_text()
    t2 = _section(text, "## 1. Table 2")
    assert _table_row(t2, "oracle (true reward)")[1:3] == ["1", "-150"]
    t3 = _section(text, "## 2. Table 3")  # tiny's improved cell is at epsilon, not the preset's
    assert _table_row(t3, "Pendulum-v1")[2:5] == ["epsilon", "1", "-300"]
    sup = text.split("Superseded results")[1]
    assert f"fingerprint {'0' * 16} -> {now}" in sup and "| -999.0 |" in sup
    assert "`Pendulum-v1/oracle/-/seed7` | -5.0 | not planned by grid `tiny` now" in sup
    assert "| -777.0 | still_pose True -> False |" in sup
    assert "| -888.0 | fit config of an earlier version (no preset) |" in sup
    assert "None: all 2 planned cells have finished." in _section(text, "## 5. Planned")


def test_a_fitted_line_no_grid_plans_is_judged_by_its_preset(tmp_path):
    """Without a grid, each fitted line is compared with its preset's config today."""
    current = _row("Hopper-v5", "improved", "ou", 0, 900.0)
    lifted = _row("Hopper-v5", "improved", "ou", 1, 500.0)
    lifted["fit"]["config"] = {**lifted["fit"]["config"], "offset": "lifted"}
    text = write_report([_write(tmp_path / "r.jsonl", [current, lifted])], grids=[]).read_text()
    assert _table_row(_section(text, "## 1. Table 2"), "improved")[1:3] == ["1", "900"]
    assert "| `Hopper-v5/improved/ou/seed1` | 500.0 | offset lifted -> absorbing |" in text


def test_report_refuses_two_grids_planning_one_cell_differently(tmp_path):
    """hopper_still_sb3 is table2_sb3's improved cells with the still-pose prior: the two
    cannot share a table row, and neither grid's lines are superseded by the other's."""
    sb3, still = (GRIDS / "table2_sb3.toml", GRIDS / "hopper_still_sb3.toml")
    a = _write(tmp_path / "a.jsonl", [_row("Hopper-v5", "oracle", None, 0, 1000.0, grid="s")])
    with pytest.raises(ValueError, match=r"grids `table2_sb3` and `hopper_still_sb3` both plan "
                                         r"the cell `Hopper-v5/improved/ou/seed0`"):
        write_report([a], tmp_path / "rep", grids=[sb3, still])
    assert write_report([a], tmp_path / "rep", grids=[sb3]).is_file()  # one at a time is fine


def test_report_merges_two_grids_that_plan_the_same_cells(tmp_path):
    """table2_drex_released plans Table 2's drex cells as they are now: reported with
    table2, a line of either grid counts for them; a grid that plans no improved cell
    judges no improved goal, and a mean <= 0 has no std/mean."""
    t2, rel = load_grid(GRIDS / "table2.toml"), load_grid(GRIDS / "table2_drex_released.toml")
    rows = [_row("Hopper-v5", "drex", "epsilon", 0, 1026.7, grid=rel.name, like=rel)]
    text = write_report([_write(tmp_path / "r.jsonl", rows)], tmp_path / "rep",
                        grids=[t2, rel]).read_text()  # fmt: skip
    hopper = _section(text, "## 1. Table 2").split("### Hopper-v5", 1)[1]
    assert _table_row(hopper, "baseline D-REX")[1:3] == ["1 of 5", "1027"]
    rows = [_row("HalfCheetah-v5", "drex", "epsilon", s, v, grid=rel.name)
            for s, v in enumerate([-700.0, 300.0])]  # fmt: skip
    text = write_report([_write(tmp_path / "n.jsonl", rows)], tmp_path / "n").read_text()
    cheetah = _section(text, "## 1. Table 2").split("### HalfCheetah-v5", 1)[1]
    assert _table_row(cheetah, "baseline D-REX")[2:6] == ["-200", "300", "707", "—"]
    assert "- no improved cells here: the goals are judged where they ran" in cheetah
    assert "improved vs baseline" not in cheetah


def test_report_shows_the_kept_policies_and_every_ppo_run(tmp_path):
    """Cells with PPO tries: the kept policy beside the final one, and each run's scores."""
    row = _row("Hopper-v5", "improved", "ou", 45, 1000.0, grid="g")
    tried = [{"seed": 45, "score": 25.7, "rescore": 25.8, "best_step": 950272, "train_s": 1.0,
              "true_mean": 1000.0, "true_mean_selected": 3300.0},
             {"seed": 1045, "score": 26.0, "rescore": 20.1, "best_step": 500000,
              "train_s": 1.0, "true_mean": 900.0, "true_mean_selected": 800.0}]
    row["train"].update({
        "selection": {"best_step": 950272, "best_mean": 25.7, "episodes": 5,
                      "history": [{"step": 50000, "mean": 1.0}] * 20,
                      "rescore": {"episodes": 10, "mean": 25.8}},
        "eval_selected": {"true_mean": 3300.0},
        "ppo_tries": {"kept_seed": 45, "tried": tried}})  # fmt: skip
    text = write_report([_write(tmp_path / "g.jsonl", [row])], grids=[]).read_text()
    kept = _section(text, ". The policy kept by its training reward")
    assert "| `Hopper-v5/improved/ou/seed45` | 1M | 1000 | 950,272 | 25.7 | 3300 | 20 x 5 " in kept
    runs = _section(text, ". PPO runs tried")
    assert "| `Hopper-v5/improved/ou/seed45` | 45 | 25.7 | 25.8 | 1000 | 3300 | kept |" in runs
    assert "| `Hopper-v5/improved/ou/seed45` | 1045 | 26.0 | 20.1 | 900 | 800 |  |" in runs
