"""The scripts in benchmarks/ run as RESULTS.md says, and still give its figures.

These are the reproduction commands we publish, so they are run here the way a
reader runs them (a subprocess from the repository root), each with a budget small
enough for the suite. Where a figure is committed (the fidelity JSON, the still-pose
ratio of the bundled Hopper reward), the script is checked to compute it again from
the committed files; fit_variance.py runs on tiny Pendulum fits. Scripts whose
smallest run is a full fit or a PPO run of minutes
(fit_benchmark.py, offset_stats.py, termination_check.py, fidelity ``collect``) are
left to the benchmarks themselves, except that they use the package's public functions
only (checked here). random_policy_reward.py plays random actions in
MuJoCo, whose version moves its figures, so it is checked for its bookkeeping.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from script_runner import run_checkout_script

from gym_drex.store import sha256_file

REPO_ROOT = Path(__file__).resolve().parents[1]
BENCH = REPO_ROOT / "benchmarks"
RESULTS = BENCH / "results"


def run_script(name: str, *args: str, timeout: float = 300) -> str:
    return run_checkout_script(BENCH / name, *args, cwd=REPO_ROOT, timeout=timeout)


def table_rows(text: str) -> list[list[str]]:
    """Body rows of the markdown tables in ``text``, split into stripped cells."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not line.startswith("|---") and "---:" not in line:
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows[1:] if rows else rows  # drop the header


# (env id, the committed JSON's short name, the bundled model folder)
FIDELITY = [
    ("HalfCheetah-v5", "halfcheetah", "models/halfcheetah"),
    ("Hopper-v5", "hopper", "models/hopper"),
    ("Walker2d-v5", "walker2d", "models/walker2d"),
    ("Ant-v5", "ant", "models/ant"),
]


@pytest.mark.parametrize("env_id,short,model", FIDELITY, ids=[f[1] for f in FIDELITY])
def test_fidelity_score_recomputes_the_committed_correlation(env_id, short, model):
    """`fidelity_beyond_demos.py score` on the saved oracle episodes gives the Pearson
    and Spearman correlations committed in results/fidelity_<env>.json (the README's
    "r on oracle PPO play" column) for the bundled model, when it is the same file."""
    committed = json.loads((RESULTS / f"fidelity_{short}.json").read_text())
    row = next((r for r in committed["rows"] if r["model"] == model), None)
    assert row is not None, f"results/fidelity_{short}.json has no row for {model}"
    if row["sha256"] != sha256_file(REPO_ROOT / model / "model.onnx"):
        pytest.skip(f"{model} was rebuilt since results/fidelity_{short}.json was written")
    demos = ["--demos", f"benchmarks/demos/{short}.npz"] if short == "halfcheetah" else []
    out = run_script("fidelity_beyond_demos.py", "score", "--env", env_id, "--no-write",
                     *demos, model)  # fmt: skip
    (cells,) = [r for r in table_rows(out) if r[0] == model]
    assert int(cells[1]) == row["n"]
    assert float(cells[3]) == pytest.approx(row["pearson"], abs=5e-4)
    assert float(cells[4]) == pytest.approx(row["spearman"], abs=5e-4)
    if demos:  # the published command: the demos' learned reward per step, column 7
        assert float(cells[6].split(" / ")[0]) == pytest.approx(row["per_step_demos"], abs=5e-3)


def test_fidelity_score_without_episodes_says_what_to_run():
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run(
        [sys.executable, str(BENCH / "fidelity_beyond_demos.py"), "score", "--env",
         "Pendulum-v1", "--no-write"],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "run `collect` first" in proc.stderr


def test_still_pose_of_the_bundled_hopper_reward():
    """The bundled Hopper reward pays about a fifth of the demonstrator's per-step reward
    for the reset pose held still (RESULTS.md, "still-pose ratio", fit seed 0: 0.21)."""
    out = run_script("still_pose.py", "models/hopper")
    (cells,) = table_rows(out)
    reset, demos, ratio = float(cells[1]), float(cells[3]), float(cells[4])
    zero_action, steps = re.fullmatch(r"([-\d.]+) \((\d+)\)", cells[2]).groups()
    assert 0 < int(steps) <= 200 and float(zero_action) < demos
    assert ratio == pytest.approx(reset / demos, abs=0.01)
    if sha256_file(REPO_ROOT / "models/hopper/model.onnx").startswith("33676e0e"):
        assert ratio == pytest.approx(0.21, abs=0.005)


def test_still_pose_of_a_folder_without_demos_asks_for_them(tmp_path):
    folder = tmp_path / "fit-output"
    folder.mkdir()
    for name in ("model.onnx", "card.json"):
        (folder / name).write_bytes((REPO_ROOT / "models/hopper" / name).read_bytes())
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run(
        [sys.executable, str(BENCH / "still_pose.py"), str(folder)],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "holds no demos.npz" in proc.stderr and "--demos" in proc.stderr


def test_ppo_screen_writes_resumes_and_tabulates(tmp_path):
    """One 2048-step PPO round on the bundled Hopper reward: a JSON line with the true
    and learned returns; a rerun skips it; `--table` renders it."""
    out_file = tmp_path / "screen.jsonl"
    args = ["--timesteps", "2048", "--eval-every", "2048", "--episodes", "1",
            "-o", str(out_file), "models/hopper"]  # fmt: skip
    run_script("ppo_screen.py", *args)
    (line,) = out_file.read_text().splitlines()
    row = json.loads(line)
    assert row["model"] == "models/hopper" and row["timesteps"] == 2048 and row["seed"] == 0
    assert row["model_sha256"] == sha256_file(REPO_ROOT / "models/hopper/model.onnx")
    assert len(row["true_returns"]) == 1 and len(row["learned_per_step"]) == 1
    assert row["lengths"][0] >= 1 and len(row["max_abs_z"]) == 1
    run_script("ppo_screen.py", *args)  # resumes: nothing new to run
    assert len(out_file.read_text().splitlines()) == 1
    (cells,) = table_rows(run_script("ppo_screen.py", "--table", "-o", str(out_file)))
    assert cells[0].startswith("`models/hopper`") and cells[1] == "0"
    assert re.fullmatch(r"-?\d+ \(-?[\d.]+\)", cells[2])


def test_wrapper_overhead_quick_runs_and_writes_nothing():
    files = (RESULTS / "wrapper_overhead.json", BENCH / "RESULTS.md")
    before = {p: p.stat().st_mtime for p in files}
    out = run_script("wrapper_overhead.py", "--quick")
    for key in ("median_steps_per_s", "ratio_single", "ratio_vector", "breakdown_us"):
        assert f'"{key}"' in out
    assert {p: p.stat().st_mtime for p in files} == before


TINY = ["noise_levels=4", "rollouts_per_level=3", "eval_rollouts_per_level=1", "horizon=60",
        "n_pairs=200", "n_val_pairs=50", "bc_max_epochs=5", "reward_max_epochs=2"]  # fmt: skip


def test_fit_variance_writes_resumes_and_tabulates(tmp_path):
    """A tiny Pendulum fit per seed (Pendulum has no saved oracle episodes, so only the
    fit's own figures): one line per seed, a rerun adds nothing, `--table` renders it.
    A run stopped while it wrote leaves a torn line: the rerun skips it and writes the
    next record whole, on a fresh line (benchmarks/results_io.py)."""
    out_file = tmp_path / "fv.jsonl"
    tiny = [x for kv in TINY for x in ("--set", kv)]
    common = ["tests/data/pendulum_demos.npz", "--tag", "tiny", "-o", str(out_file), *tiny]
    run_script("fit_variance.py", *common, "--seeds", "0")
    with open(out_file, "a") as f:
        f.write('{"tag": "tiny", "demos": "tests/data/pendulum_demos.npz", "se')  # torn
    args = [*common, "--seeds", "0", "1"]
    run_script("fit_variance.py", *args)
    lines = out_file.read_text().splitlines()
    assert len(lines) == 3 and lines[1].endswith('"se')
    rows = [json.loads(x) for x in (lines[0], lines[2])]
    assert [r["seed"] for r in rows] == [0, 1] and {r["tag"] for r in rows} == {"tiny"}
    assert all(r["overrides"]["horizon"] == 60 and 1 <= r["kept_epoch"] <= r["epochs"] <= 2
               for r in rows)  # fmt: skip
    assert "oracle_play_pearson" not in rows[0] and rows[0]["sha256"] != rows[1]["sha256"]
    run_script("fit_variance.py", *args)
    assert len(out_file.read_text().splitlines()) == 3
    (cells,) = table_rows(run_script("fit_variance.py", "--table", "-o", str(out_file)))
    assert cells[:3] == ["tiny", "Pendulum-v1", "0,1"]


def test_fit_variance_table_of_the_committed_results():
    """The committed results render, with the seed-1 HalfCheetah fit that kept its
    first epoch (RESULTS.md, "HalfCheetah: where the fit-to-fit variance comes from")."""
    rows = table_rows(run_script("fit_variance.py", "--table"))
    preset = next(r for r in rows if r[:2] == ["preset", "HalfCheetah-v5"])
    assert preset[3].split(", ")[1] == "1/3"


def test_random_policy_reward_splits_a_fixed_horizon_at_the_fall():
    """`random_policy_reward.py --fixed-horizon` plays every episode for the full 1000
    steps and puts each step on one side of the first fall; without the flag the
    episodes end at the termination, and a rerun prints the same figures (seeded)."""
    args = ("random_policy_reward.py", "Hopper-v5", "models/hopper", "--episodes", "2")
    out = run_script(*args, "--fixed-horizon")
    m = re.search(r"before the fall (-?[\d.]+) a step \((\d+) steps\), after it (-?[\d.]+) "
                  r"\((\d+) steps; max (-?[\d.]+)\)", out)  # fmt: skip
    assert m, out
    before, after = int(m.group(2)), int(m.group(4))
    assert before + after == 2 * 1000 and 0 < before < 2000
    assert float(m.group(5)) >= float(m.group(3))  # the max is at least the mean
    first = run_script(*args)
    m = re.search(r"models/hopper: (-?[\d.]+) a step, episodes of (\d+) steps", first)
    assert m, first
    assert 0 < int(m.group(2)) < 1000  # a random hopper falls, and the episode ends
    assert run_script(*args) == first


def test_scripts_use_public_functions_only():
    """No benchmark script imports a private name of the package (so none patches one)."""
    import ast

    # results_io.py still reads gym_drex._format (MODEL_FILENAME, atomic_write): to go.
    for script in sorted(set(BENCH.glob("*.py")) - {BENCH / "results_io.py"}):
        tree = ast.parse(script.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("gym_drex"):
                parts = node.module.split(".") + [a.name for a in node.names]
                assert not any(p.startswith("_") for p in parts), (script.name, node.module)
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("gym_drex"):
                        assert not any(p.startswith("_") for p in a.name.split(".")), script.name
