"""Results files of the benchmark scripts, and the rows of earlier versions.

Every script here appends one line per finished run and skips, on a rerun, the runs
it finds. A script stopped in the middle of a write leaves a torn last line: reading
skips it, and the next append starts on a fresh line so its record stays whole. (The
grid runner, ``gym-drex bench``, does the same for its results file.)

Migrating old results is the benchmarks' business, not the library's: gym-drex 1.0
reads 1.0 rows only (its fit config as 1.0's FitConfig records it, paths relative to
the repository). Rows that ``gym-drex bench`` 0.1.0 wrote record 0.1.0's FitConfig,
whose every knob is a field there. :func:`upgrade_row` turns such a row into the 1.0
row of the same run, where 1.0's grid runs exactly what the row ran; the others stay
as they are, a record of what 1.0 no longer runs (the library lists them as
superseded). An upgraded row keeps the 0.1.0 fit config and fingerprint under
``upgraded`` (and its card's ``fit_config`` as the fit wrote it).

The reports of the grids' results are not committed: ``reports`` renders them all
again (``gym-drex bench --report``, one folder per report under benchmarks/reports/).

    python benchmarks/fit_variance.py ...   # imports this module from its own folder
    python benchmarks/results_io.py upgrade benchmarks/results/table2.jsonl \\
        benchmarks/grids/table2.toml benchmarks/grids/table3.toml   # rewrites it in place
    python benchmarks/results_io.py reports  # benchmarks/reports/<report>/*.md and .png
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

# Appends as the grid runner does: on a fresh line after a torn one, flushed to disk.
from gym_drex.bench.results import append_line as append_row

__all__ = ["read_rows", "append_row", "onnx_file", "model_sha256", "upgrade_row",
           "upgrade_file", "write_reports", "REPORTS"]  # fmt: skip

HERE = Path(__file__).resolve().parent
#: The reports ``reports`` renders: folder name -> the results files (in results/) it
#: reads; each report's planned cells are those of the grids its rows name.
REPORTS: dict[str, tuple[str, ...]] = {
    "table2": ("table2", "table2_drex_released"),  # Table 2 and Table 3, the zoo's PPO
    "table2_sb3": ("table2_sb3", "table2_drex_released_sb3"),  # Hopper, SB3's PPO
    "hopper_recipe": ("hopper_still_lifted_rescore_sb3_fresh", "hopper_recipe_sb3_fresh2"),
    **{name: (name,) for name in ("hopper_still_sb3", "halfcheetah_still",
                                  "walker2d_offset_floor", "walker2d_offset_lifted",
                                  "walker2d_still")},
}  # fmt: skip

#: 0.1.0's FitConfig of each preset, as its rows record it (``FitConfig.improved()`` and
#: ``FitConfig.drex()`` of gym-drex 0.1.0, the drex preset as it stood from 2026-12-17).
OLD_PRESETS: dict[str, dict[str, Any]] = {
    "improved": {
        "seed": 0, "bc_hidden": [256, 256], "bc_lr": 0.001, "bc_batch_size": 256,
        "bc_max_epochs": 200, "bc_patience": 10, "bc_val_fraction": 0.1, "noise": "ou",
        "noise_levels": 20, "max_noise": 0.95, "rollouts_per_level": 5,
        "eval_rollouts_per_level": 2, "horizon": 1000, "fixed_horizon": True,
        "snippet_length": 50, "n_pairs": 6000, "n_val_pairs": 1000, "noise_margin": 0.3,
        "short_rollouts": "drop", "pairs_per_net": False, "still_pose_level": None,
        "gamma": 0.99, "eta": 0.1, "clip": 50.0, "ensemble_size": 1, "n_fits": 1,
        "fit_tries": 1, "reward_hidden": [], "normalize_input": True, "output": "tanh",
        "nonnegative": True, "offset": "absorbing", "use_action": False, "reward_lr": 0.01,
        "reward_weight_decay": 0.1, "decay_biases": True, "reward_batch_size": 64,
        "reward_max_epochs": 20, "reward_patience": 2, "reward_min_delta": 0.001,
        "n_envs": 0, "torch_threads": 1,
    },
    "drex": {
        "seed": 0, "bc_hidden": [256, 256], "bc_lr": 0.001, "bc_batch_size": 256,
        "bc_max_epochs": 200, "bc_patience": 10, "bc_val_fraction": 0.1, "noise": "epsilon",
        "noise_levels": 20, "max_noise": 0.95, "rollouts_per_level": 5,
        "eval_rollouts_per_level": 2, "horizon": 1000, "fixed_horizon": False,
        "snippet_length": 50, "n_pairs": 6000, "n_val_pairs": 1000, "noise_margin": 0.3,
        "short_rollouts": "whole", "pairs_per_net": True, "still_pose_level": None,
        "gamma": 1.0, "eta": 0.0, "clip": None, "ensemble_size": 3, "n_fits": 1,
        "fit_tries": 1, "reward_hidden": [256, 256], "normalize_input": False,
        "output": "linear", "nonnegative": False, "offset": "floor", "use_action": False,
        "reward_lr": 0.0001, "reward_weight_decay": 0.02, "decay_biases": False,
        "reward_batch_size": 64, "reward_max_epochs": 20, "reward_patience": 2,
        "reward_min_delta": 0.001, "n_envs": 0, "torch_threads": 1,
    },
}  # fmt: skip

#: Knobs 0.1.0 added after some of its rows were recorded, with the value those rows
#: ran: a recorded config without one ran with this value (0.1.0's ``LEGACY_KNOBS``,
#: and the knobs it added at their old behaviour).
OLD_LATE_KNOBS: dict[str, Any] = {
    "offset": "floor", "short_rollouts": "drop", "pairs_per_net": False, "decay_biases": True,
    "still_pose_level": None, "n_fits": 1, "fit_tries": 1,
}
#: 1.0 FitConfig fields that 0.1.0's had under the same name and meaning.
SHARED_FIELDS = ("seed", "noise", "horizon", "offset", "use_action", "noise_levels",
                 "rollouts_per_level", "eval_rollouts_per_level", "n_pairs", "n_val_pairs",
                 "bc_max_epochs", "reward_max_epochs")  # fmt: skip
#: 0.1.0's selection, as 1.0's ``ppo_tries`` runs it (gym_drex.bench.scoring).
OLD_SELECTION = {"every": 50_000, "episodes": 5, "rescore_episodes": 10}


def read_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The complete JSON-object lines of ``path``, oldest first ([] when it is absent).

    Example:
        >>> read_rows("/nonexistent.jsonl")
        []
    """
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a torn line, from a run stopped while it wrote
        if isinstance(row, dict):
            out.append(row)
    return out


def onnx_file(path: str | os.PathLike) -> Path:
    """The ``.onnx`` file of a model: ``path`` itself, or ``model.onnx`` in a folder.

    Example:
        >>> import tempfile
        >>> onnx_file(tempfile.mkdtemp()).name, onnx_file("reward.onnx").name
        ('model.onnx', 'reward.onnx')
    """
    path = Path(path)
    return path / "model.onnx" if path.is_dir() else path  # a model folder's (docs/)


def model_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a model's ``.onnx`` file (a folder or the file itself): the key a
    result row records so a rebuilt model is never mistaken for the old one.

    Example:
        >>> len(model_sha256("models/hopper"))  # doctest: +SKIP
        64
    """
    from gym_drex.store import sha256_file

    return sha256_file(onnx_file(path))


def old_config(config: dict[str, Any]) -> dict[str, Any]:
    """The 0.1.0 FitConfig dict that ran what the 1.0 fit config dict ``config`` runs:
    its preset's 0.1.0 knobs, the shared fields, and the still-pose prior at 0.1.0's
    level 0.8. (1.0's drex preset has no offset; 0.1.0's recorded ``"floor"``, unused
    with ``nonnegative`` off.)

    Example:
        >>> new = {"preset": "improved", "seed": 3, "noise": "ou", "horizon": 1000,
        ...        "offset": "lifted", "still_pose": True, "use_action": False,
        ...        "noise_levels": 20, "rollouts_per_level": 5, "eval_rollouts_per_level": 2,
        ...        "n_pairs": 6000, "n_val_pairs": 1000, "bc_max_epochs": 200,
        ...        "reward_max_epochs": 20}
        >>> old = old_config(new)
        >>> old["seed"], old["offset"], old["still_pose_level"], old["n_fits"]
        (3, 'lifted', 0.8, 1)
    """
    base = OLD_PRESETS[config["preset"]]
    out = {**base, **{k: config[k] for k in SHARED_FIELDS}}
    out["still_pose_level"] = 0.8 if config["still_pose"] else None
    if config["offset"] is None:
        out["offset"] = base["offset"]
    return out


def _selection_ok(train: dict[str, Any], tries: int) -> bool:
    """Whether a row's PPO ran 1.0's ``ppo_tries = tries``: no selection for one run;
    for more, every run with 1.0's selection and rescoring, compared by the rescore."""
    sel = train.get("selection")
    if tries == 1:
        return sel is None and "ppo_tries" not in train
    runs = (train.get("ppo_tries") or {}).get("tried") or []
    return (sel is not None and len(runs) == tries and all("rescore" in t for t in runs)
            and (sel.get("every"), sel.get("episodes")) == (OLD_SELECTION["every"],
                                                             OLD_SELECTION["episodes"])
            and (sel.get("rescore") or {}).get("episodes") == OLD_SELECTION["rescore_episodes"])


def relative_paths(row: dict[str, Any], old_root: str | os.PathLike) -> dict[str, Any]:
    """``row`` with its model paths (``fit.model_dir``, ``train.reward_model``) relative
    to ``old_root``, the repository the row was run in, where they lie inside it.

    Example:
        >>> relative_paths({"fit": {"model_dir": "/w/runs/m"}, "train": {}}, "/w")["fit"]
        {'model_dir': 'runs/m'}
    """
    from gym_drex.bench.results import record_path

    row = json.loads(json.dumps(row))
    for part, key in (("fit", "model_dir"), ("train", "reward_model")):
        entry = row.get(part) or {}
        if isinstance(entry.get(key), str) and os.path.isabs(entry[key]):
            entry[key] = record_path(entry[key], old_root)
    return row


def upgrade_row(row: dict[str, Any], grid: Any) -> dict[str, Any] | None:
    """The 1.0 row of a 0.1.0 row of ``grid`` (a 1.0 :class:`~gym_drex.bench.grid_file.Grid`),
    or None where 1.0's grid would not run what the row ran: another cell, budget,
    evaluation, PPO settings, PPO tries or fit config. The 1.0 row records 1.0's fit
    config and fingerprint; ``upgraded`` keeps the 0.1.0 ones, so a row upgraded before
    is upgraded again from them (to follow a grid file that changed).

    Example:
        >>> upgrade_row({"cell": "E-v0/oracle/-/seed9", "timesteps": 1}, grid=None) is None
        True
    """
    if grid is None or (row.get("train") or {}).get("versions", {}).get("gym_drex") != "0.1.0":
        return None
    before = row.get("upgraded") or {"fingerprint": row.get("fingerprint"),
                                     "fit_config": (row.get("fit") or {}).get("config")}
    cells = {c.key: c for c in grid.cells()}
    cell, train = cells.get(row.get("cell")), row["train"]
    same_run = (cell is not None and row.get("timesteps") == grid.timesteps
                and row.get("ppo", "zoo") == grid.ppo and "ppo_kwargs" not in row
                and "ppo_seed" not in row and train["eval"]["episodes"] == grid.eval_episodes
                and _selection_ok(train, grid.ppo_tries))  # fmt: skip
    if not same_run:
        return None
    config, recorded = grid.fit_config(cell), before["fit_config"]
    if config is not None:
        if not isinstance(recorded, dict) or {**OLD_LATE_KNOBS, **recorded} != old_config(config):
            return None
    new = json.loads(json.dumps(row))
    if config is not None:
        new["fit"]["config"] = config
    new["fingerprint"] = grid.fingerprint(cell)
    new["upgraded"] = {"from": "gym-drex 0.1.0", "by": "benchmarks/results_io.py", **before}
    return new


def _grid_of(row: dict[str, Any], grids: list) -> Any:
    """The grid that plans a row's cell: the one the row names, else the first that
    plans it (a cell can move between grids, as Table 2's epsilon cells moved to
    Table 3's when the improved preset's noise became OU), else None."""
    planned = [g for g in grids if row.get("cell") in {c.key for c in g.cells()}]
    named = [g for g in planned if g.name == row.get("grid")]
    return (named or planned or [None])[0]


def upgrade_file(results: str | os.PathLike, grid_files: list[str | os.PathLike],
                 old_root: str | os.PathLike | None = None) -> tuple[int, int]:  # fmt: skip
    """Rewrite ``results`` in place (atomically): every row with repository-relative
    model paths (:func:`relative_paths`, ``old_root`` defaulting to this repository),
    and each 0.1.0 row that its grid (the one of ``grid_files`` that plans its cell)
    runs in 1.0 upgraded (:func:`upgrade_row`). Torn lines are dropped. Returns (rows upgraded,
    rows in the file).

    Example:
        >>> upgrade_file("/nonexistent.jsonl", ["benchmarks/grids/tiny.toml"])  # doctest: +SKIP
        (0, 0)
    """
    from gym_drex.bench.grid_file import load_grid
    from gym_drex.bench.results import repository_root

    grids = [load_grid(f, check_envs=False) for f in grid_files]
    root = old_root or repository_root(Path(results).parent)
    rows = [relative_paths(r, root) for r in read_rows(results)]
    upgraded = [upgrade_row(r, _grid_of(r, grids)) for r in rows]
    out = [new if new is not None else r for r, new in zip(rows, upgraded, strict=True)]
    tmp = Path(f"{results}.upgrading")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in out))
    os.replace(tmp, results)  # the file is whole before and after, never half-written
    return sum(new is not None for new in upgraded), len(rows)


def write_reports(out: str | os.PathLike = HERE / "reports") -> list[Path]:
    """Render every report of :data:`REPORTS` into ``out/<name>/`` with
    ``gym-drex bench --report``'s function; returns the reports written.

    Example:
        >>> write_reports("/tmp/reports")  # doctest: +SKIP
        [PosixPath('/tmp/reports/table2/report.md'), ...]
    """
    from gym_drex.bench.report import write_report

    return [write_report([HERE / "results" / f"{f}.jsonl" for f in files], Path(out) / name)
            for name, files in REPORTS.items()]  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description="Upgrade the rows of gym-drex bench 0.1.0 in a "
                                "results file to 1.0 rows, in place, or render the grids' "
                                "reports (see this module's docstring).")
    sub = p.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("upgrade", help="upgrade RESULTS's rows that their GRID runs in 1.0")
    up.add_argument("results")
    up.add_argument("grids", nargs="+", metavar="GRID", help="the grid files of its rows")
    up.add_argument("--old-root", default=None,
                    help="the repository the rows were run in (default: this one)")
    rep = sub.add_parser("reports", help="render the grids' reports (see REPORTS)")
    rep.add_argument("--out", default=str(HERE / "reports"), help="default: benchmarks/reports")
    a = p.parse_args()
    if a.cmd == "reports":
        for path in write_reports(a.out):
            print(f"wrote {path}")
        return
    n, total = upgrade_file(a.results, a.grids, a.old_root)
    print(f"{a.results}: {n} of {total} rows upgraded to 1.0")


if __name__ == "__main__":
    main()
