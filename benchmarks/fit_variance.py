"""Fit-to-fit variance of a preset: the same demos fitted at several seeds, each fit
scored without PPO.

Per fit: the reward phase's epochs (and the epoch whose weights were kept), the
validation pair accuracy, the held-out correlation on noise rollouts, the correlation
on the saved oracle PPO episodes (results/fidelity/<env>/, from
``fidelity_beyond_demos.py collect``) overall and on those better than the
demonstrator, and the idle check (reset pose held / demos, per step). The true reward
is read only to score, as in every fidelity figure; the fits never see it.

One JSON line per (tag, env, seed) is appended to ``--out``; a rerun skips what is there.
``--set FIELD=VALUE`` sets a FitConfig field (a JSON value), e.g. ``still_pose=true`` or,
for a quick check, a budget field such as ``n_pairs=500``:

    python benchmarks/fit_variance.py benchmarks/demos/halfcheetah.npz --demo-return 785 \\
        --seeds 0 1 2 3 4 --tag preset
    python benchmarks/fit_variance.py benchmarks/demos/hopper.npz --seeds 0 1 2 \\
        --tag still --set still_pose=true
    python benchmarks/fit_variance.py --table

Rows recorded before 1.0 may name method constants that are no FitConfig field any
more (``reward_patience``, say); ``--table`` still renders them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
from results_io import append_row, read_rows  # this folder's results-file helpers

HERE = Path(__file__).resolve().parent
OUT = HERE / "results" / "fit_variance.jsonl"


def parse_set(items: list[str]) -> dict:
    """``["still_pose=true", "n_pairs=500"]`` -> ``{"still_pose": True, "n_pairs": 500}``."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"`--set` takes FIELD=VALUE; got {item!r}")
        out[key] = json.loads(value)
    return out


def score_fit(
    demos: str, seed: int, preset: str, overrides: dict, demo_return: float | None
) -> dict:
    """Fit ``demos`` at ``seed`` with the preset and ``overrides`` (FitConfig fields;
    nothing written) and
    score the fit as the module docstring says.

    Example:
        >>> score_fit("benchmarks/demos/hopper.npz", 0, "improved", {}, 1149)["kept_epoch"]
        ... # doctest: +SKIP
        3
    """
    import torch

    from gym_drex import FitConfig, fit
    from gym_drex.fit.report import pearson

    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    from fidelity_beyond_demos import load_episodes  # the sibling script's saved episodes

    torch.set_num_threads(1)
    result = fit(demos, config=FitConfig(preset=preset, seed=seed, **overrides))
    r = result.report
    eps = load_episodes(r["env_id"])
    row = {
        "env_id": r["env_id"], "seed": seed, "preset": preset, "overrides": overrides,
        "sha256": result.card["sha256"],
        "epochs": r["reward"]["epochs"],
        "kept_epoch": min(r["reward"]["history"], key=lambda h: h["val_loss"])["epoch"],
        "val_pair_accuracy": r["pair_accuracy"]["val"],
        "held_out_pearson": r["held_out"]["pearson"],
        "idle_ratio": (r.get("idle") or {}).get("ratio"),
        "fit_s": r["times_s"]["total"],
    }  # fmt: skip
    if eps:
        true = np.array([e["true"] for e in eps])
        learned = np.array([float(result.predict(e["obs"]).sum()) for e in eps])
        row.update(oracle_play_n=len(eps), oracle_play_pearson=pearson(learned, true))
        if demo_return is not None:
            better = true > demo_return
            row.update(n_better=int(better.sum()),
                       better_pearson=pearson(learned[better], true[better]))  # fmt: skip
    return row


def table(path: Path) -> str:
    """The results as markdown: one row per (tag, env), one column per figure, the
    seeds' values in order."""
    rows = read_rows(path)
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["tag"], r["env_id"]), []).append(r)
    cols = [("kept_epoch", "kept epoch / epochs", None), ("held_out_pearson", "r, noise", 3),
            ("better_pearson", "r, oracle play > demo", 3), ("idle_ratio", "idle ratio", 2)]
    out = ["| tag | env | seeds | " + " | ".join(c[1] for c in cols) + " |",
           "|---|---|---|" + "---|" * len(cols)]  # fmt: skip
    for (tag, env), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        cells = []
        for key, _, nd in cols:
            if key == "kept_epoch":
                cells.append(", ".join(f"{r['kept_epoch']}/{r['epochs']}" for r in rs))
            else:
                cells.append(", ".join("-" if r.get(key) is None else f"{r[key]:.{nd}f}"
                                       for r in rs))  # fmt: skip
        seeds = ",".join(str(r["seed"]) for r in rs)
        out.append(f"| {tag} | {env} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("demos", nargs="?")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--preset", choices=["improved", "drex"], default="improved")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--tag", default="preset", help="names this set of overrides in --out")
    p.add_argument("--demo-return", type=float, default=None,
                   help="the demonstrator's average true return (for the 'better' column)")
    p.add_argument("-o", "--out", type=Path, default=OUT)
    p.add_argument("--table", action="store_true", help="print --out as markdown and exit")
    a = p.parse_args()
    if a.table:
        print(table(a.out))
        return
    if not a.demos:
        p.error("give a demos file (or --table)")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    overrides = parse_set(a.set)
    done = {(r["tag"], r["demos"], r["seed"]) for r in read_rows(a.out)}
    for seed in a.seeds:
        if (a.tag, a.demos, seed) in done:
            continue
        row = {"tag": a.tag, "demos": a.demos,
               **score_fit(a.demos, seed, a.preset, overrides, a.demo_return)}  # fmt: skip
        append_row(a.out, row)
        print(json.dumps({k: row[k] for k in ("tag", "env_id", "seed", "kept_epoch",
                                               "held_out_pearson", "better_pearson")
                          if k in row}), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
