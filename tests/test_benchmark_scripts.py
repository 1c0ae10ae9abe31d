"""The scripts in benchmarks/ run as RESULTS.md says, and still give its figures.

These are the reproduction commands we publish, so they are run here the way a
reader runs them (a subprocess from the repository root), each with a budget small
enough for the suite. Where a figure is committed (the fidelity JSON, the still-pose
ratio of the bundled Hopper reward), the script is checked to compute it again from
the committed files; fit_variance.py and fit_members.py run on tiny Pendulum fits. Scripts whose
smallest run is a full fit or a PPO run of minutes
(fit_benchmark.py, offset_stats.py, termination_check.py, fidelity ``collect``) are
left to the benchmarks themselves. random_policy_reward.py plays random actions in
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
    ("gymnasium_robotics:PointMaze_UMazeDense-v3", "pointmaze_umazedense",
     "models/pointmaze_umaze_dense"),  # Dict observations, saved flattened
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
        "snippet_length=20", "n_pairs=200", "n_val_pairs=50", "bc_max_epochs=5",
        "reward_max_epochs=2"]  # fmt: skip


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


def test_fidelity_score_average_of_one_model_twice_is_that_model(tmp_path):
    """`score --average` adds the step-by-step mean of the models' rewards as one more
    row; the mean of a model and its copy scores exactly as the model does."""
    copy = tmp_path / "copy.onnx"
    copy.write_bytes((REPO_ROOT / "models/hopper/model.onnx").read_bytes())
    out = run_script("fidelity_beyond_demos.py", "score", "--env", "Hopper-v5", "--no-write",
                     "--average", "models/hopper", str(copy))  # fmt: skip
    rows = {r[0]: r[1:] for r in table_rows(out)}
    assert rows["mean of the 2 models above"] == rows["models/hopper"] == rows[str(copy)]


def test_fit_members_splits_an_averaged_model_into_its_fits(tmp_path):
    """`fit_members.py` scores each fit of an ``n_fits`` model apart: the fits' rewards
    average to the model's, and the average row is report.json's ``idle``; fit 0 is the
    single fit of the model's seed."""
    from fit_helpers import pendulum_demos, tiny_config

    import gym_drex

    demos = tmp_path / "demos.npz"
    pendulum_demos().save(demos)
    cfg = tiny_config(reward_hidden=(), n_fits=2, seed=1)
    res = gym_drex.fit(demos, config=cfg, out_dir=tmp_path / "avg")
    alone = gym_drex.fit(demos, config=tiny_config(reward_hidden=(), seed=1))
    out = run_script("fit_members.py", "--demos", str(demos), str(tmp_path / "avg"))
    rows = {r[1]: [float(v) for v in r[2:]] for r in table_rows(out)}
    assert list(rows) == ["1", "1001", "average"]
    idle = res.report["idle"]
    assert rows["average"] == pytest.approx([idle["reset_pose"], idle["demos"], idle["ratio"]],
                                            abs=2e-3)  # fmt: skip
    for col in (0, 1):  # printed to 3 decimals
        assert (rows["1"][col] + rows["1001"][col]) / 2 == pytest.approx(rows["average"][col],
                                                                          abs=2e-3)
    assert rows["1"][:2] == pytest.approx(
        [alone.report["idle"]["reset_pose"], alone.report["idle"]["demos"]], abs=2e-3)


def test_shared_starts_refits_from_shared_start_states(tmp_path, monkeypatch):
    """`shared_starts.py` refits with every noise level started from the same reset
    states (and same-start, same-time pairs): the script's model is the one its
    context manager gives in-process, differs from the plain fit of the same knobs,
    and the package's functions are back once the block ends."""
    monkeypatch.syspath_prepend(str(BENCH))
    import shared_starts

    import gym_drex
    import gym_drex.fit.pipeline as pipeline
    from gym_drex.fit.config import FitConfig

    demos = "tests/data/pendulum_demos.npz"
    tiny = [x for kv in TINY for x in ("--set", kv)]
    out = run_script("shared_starts.py", str(REPO_ROOT / demos), "-o", str(tmp_path / "probe"),
                     "--pairs", "same-start", *tiny)  # fmt: skip
    assert "held-out r" in out
    config = FitConfig.improved(**{k: json.loads(v) for k, v in (kv.split("=") for kv in TINY)})
    before = (pipeline.collect_rollouts, pipeline.sample_pairs)
    with shared_starts.shared_starts(config, same_start_pairs=True):
        gym_drex.fit(REPO_ROOT / demos, config=config, out_dir=tmp_path / "inproc")
    assert (pipeline.collect_rollouts, pipeline.sample_pairs) == before
    gym_drex.fit(REPO_ROOT / demos, config=config, out_dir=tmp_path / "plain")
    sha = {k: sha256_file(tmp_path / k / "model.onnx") for k in ("probe", "inproc", "plain")}
    assert sha["probe"] == sha["inproc"] != sha["plain"]
    with pytest.raises(ValueError, match="still_pose_level"):
        with shared_starts.shared_starts(FitConfig.improved(still_pose_level=0.8),
                                         same_start_pairs=True):
            pass


def test_raised_offset_raises_the_absorbing_constant_where_the_guard_fires(monkeypatch):
    """`raised_offset.py`: where the guard would switch to the floor, the absorbing
    constant is kept and raised so the noisier half scores `margin` standard
    deviations a step before termination; elsewhere the package's decision stands."""
    monkeypatch.syspath_prepend(str(BENCH))
    import numpy as np
    import raised_offset
    import torch

    import gym_drex.fit.pipeline as pipeline
    from gym_drex.fit.preferences import SnippetBank
    from gym_drex.fit.reward_net import RewardEnsemble, RewardNet
    from gym_drex.fit.rollouts import Rollout

    def case(after: float):
        """R(s') = s'[0]; both rollouts end at step 2. Before it, the calm one (level
        0) scores 0.5 a step and the noisy one (0.9) 0.1 and 0.3; after it, `after`."""
        net = RewardNet(1, hidden=(), output="linear")
        with torch.no_grad():
            net.net[0].weight.fill_(1.0), net.net[0].bias.fill_(0.0)
        rollouts = []
        for level, (a, b) in ((0.0, (0.5, 0.5)), (0.9, (0.1, 0.3))):
            obs = np.array([[0.0], [a], [b], [after], [after]], np.float32)
            rollouts.append(Rollout(obs, np.zeros((4, 1)), np.zeros(4), level, 4, ended=2))
        return RewardEnsemble([net]), SnippetBank(rollouts), rollouts

    pays, costs = case(0.3), case(0.1)  # ending an episode pays / costs the noisy one
    before = (pipeline._offset, pipeline._raw_reward)
    with raised_offset.raised_offset(0.5) as decisions:
        with pytest.warns(UserWarning, match="using offset='floor'"):  # the package's
            raised = pipeline._offset(*pays[:2], "linear", "absorbing", pays[2])
        kept = pipeline._offset(*costs[:2], "linear", "absorbing", costs[2])
    assert (pipeline._offset, pipeline._raw_reward) == before
    # The noisy rollout's states before termination: mean 0.2, std 0.1.
    assert raised["rule"] == "absorbing-raised" and raised["margin"] == 0.5
    assert raised["value"] == pytest.approx(-0.2 + 0.05)
    assert raised["absorbing"] == pytest.approx(-0.3) and raised["guard"] == pytest.approx(-0.1)
    assert raised["noisier_half_before_termination"] == pytest.approx(0.05)
    assert kept == pipeline._offset(*costs[:2], "linear", "absorbing", costs[2])
    assert kept["rule"] == "absorbing" and decisions == [raised, kept]
    with pytest.raises(ValueError, match=r"`margin` should be >= 0. Received -1"):
        with raised_offset.raised_offset(-1):
            pass


def test_raised_offset_lift_start_is_the_package_rule(monkeypatch, capsys):
    """`raised_offset.py --lift-start` runs the package's offset "lifted" (its margin
    is fixed), so a margin of its own is refused before anything is fitted."""
    monkeypatch.syspath_prepend(str(BENCH))
    import raised_offset

    with pytest.raises(SystemExit) as e:
        raised_offset.main(["demos.npz", "-o", "out", "--lift-start", "--margin", "0.1"])
    assert e.value.code == 2
    assert "--margin is the package's 0.05 with --lift-start" in capsys.readouterr().err


def test_old_input_scale_restores_the_earlier_rule_for_both_standardisations(monkeypatch):
    """`old_input_scale.py` gives a dimension that does not move the scale 1e-6 (the
    rule before the fix), in the BC policy's and the reward net's standardisation."""
    import numpy as np

    import gym_drex.fit.bc as bc
    import gym_drex.fit.reward_net as reward_net

    monkeypatch.syspath_prepend(str(BENCH))
    import old_input_scale

    x = np.array([[0.0, 5.0], [2.0, 5.0]], np.float32)
    assert bc.input_stats(x)[1].tolist() == pytest.approx([1.0, 1.0])  # the current rule
    mean, scale = old_input_scale.old_input_stats(x)
    assert mean.tolist() == [1.0, 5.0] and scale.tolist() == pytest.approx([1.0, 1e-6])
    # main() swaps the rule in where the fit reads it (undone after the test).
    monkeypatch.setattr(bc, "input_stats", bc.input_stats)
    monkeypatch.setattr(reward_net, "input_stats", reward_net.input_stats)
    assert old_input_scale.main(["models", "list"]) == 0
    assert bc.input_stats is reward_net.input_stats is old_input_scale.old_input_stats
