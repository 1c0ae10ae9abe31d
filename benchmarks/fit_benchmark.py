"""Fit benchmark: wall time per phase, pair accuracy and held-out correlation.

Runs ``gym_drex.fit`` for every (env, preset, seed) and appends one JSON line per
finished fit to ``benchmarks/results/fit.jsonl``; a rerun skips fits already there,
so a stopped run continues. ``--report`` rewrites the fit section of
``benchmarks/RESULTS.md`` (between its marker comments) from the results file.

    python benchmarks/fit_benchmark.py                 # run what is missing
    python benchmarks/fit_benchmark.py --report        # tables only
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from results_io import append_row, read_rows  # this folder's results-file helpers

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "fit.jsonl"
DEMOS = {"HalfCheetah-v5": HERE / "demos" / "halfcheetah.npz",
         "Hopper-v5": HERE / "demos" / "hopper.npz"}  # fmt: skip
PRESETS = ("improved", "drex")
SEEDS = (0, 1, 2)
BEGIN, END = "<!-- fit-benchmark:begin -->", "<!-- fit-benchmark:end -->"


def key(env_id: str, preset: str, seed: int) -> str:
    return f"{env_id}/{preset}/seed{seed}"


def now_config(env_id: str, preset: str, seed: int) -> dict:
    """The 1.0 fit config a line of ``preset`` at ``seed`` records: noise and offset
    resolved for the env as the fit resolves them (HalfCheetah never terminates, so
    its improved fits run "floor")."""
    from gym_drex.fit.config import FitConfig, offset_for_env
    from gym_drex.fit.rollouts import watches_termination

    cfg = FitConfig(preset=preset, seed=seed)
    m = cfg.method
    offset = offset_for_env(m.offset, watches_termination(env_id, m.fixed_horizon))
    return {**cfg.to_dict(), "noise": m.noise, "offset": offset}  # both envs: Box actions


def current(row: dict) -> bool:
    """Whether a line was fitted with its preset's current method: a 1.0 line records
    the same config; a 0.1.0 line (no ``preset`` in its config) the 0.1.0 knobs that run
    it (results_io.old_config). Lines without a config predate both."""
    from results_io import OLD_LATE_KNOBS, old_config

    recorded = row.get("config")
    if not recorded:
        return False
    now = now_config(row["env_id"], row["preset"], row["seed"])
    if "preset" in recorded:
        return recorded == now
    return {**OLD_LATE_KNOBS, **recorded} == old_config(now)


def rows() -> list[dict]:
    """Complete lines of the results file, oldest first."""
    return [r for r in read_rows(RESULTS) if "key" in r]


def done() -> set[str]:
    return {r["key"] for r in rows() if current(r)}


def run() -> None:
    import torch

    from gym_drex import fit
    from gym_drex.fit.config import FitConfig

    torch.set_num_threads(1)
    finished = done()
    for seed in SEEDS:
        for env_id, demos in DEMOS.items():
            for preset in PRESETS:
                k = key(env_id, preset, seed)
                if k in finished:
                    continue
                t = time.perf_counter()
                with tempfile.TemporaryDirectory() as tmp:
                    res = fit(demos, config=FitConfig(preset=preset, seed=seed),
                              out_dir=Path(tmp) / "m")  # fmt: skip
                r = res.report
                line = {
                    "key": k, "env_id": env_id, "preset": preset, "seed": seed,
                    "times_s": r["times_s"], "wall_s": round(time.perf_counter() - t, 2),
                    "pair_accuracy": r["pair_accuracy"], "pearson": r["held_out"]["pearson"],
                    "spearman": r["held_out"]["spearman"],
                    "train_rollouts_pearson": r["train_rollouts"]["pearson"],
                    "config": r["config"],
                    "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                "load_avg_1m": os.getloadavg()[0]},
                }  # fmt: skip
                append_row(RESULTS, line)
                print(f"{k}: {r['times_s']['total']:.1f} s, val acc "
                      f"{r['pair_accuracy']['val']:.3f}, r {r['held_out']['pearson']:.3f}",
                      flush=True)  # fmt: skip


def report() -> str:
    every = rows()
    fresh = [r for r in every if current(r)]
    live = list({r["key"]: r for r in fresh}.values())  # the last run of each fit
    med = statistics.median
    lines = [
        BEGIN,
        "## Fit: time, pair accuracy, held-out correlation",
        "",
        "`python benchmarks/fit_benchmark.py` (then `--report`): `gym_drex.fit` on the "
        "benchmark demos (benchmarks/demos/), default knobs of each preset, seeds "
        f"{', '.join(map(str, SEEDS))}; medians over seeds, one fit at a time, one torch "
        "thread, on the project's 2-core machine while the PPO grid used both cores (the "
        "load average is recorded per fit in results/fit.jsonl, so times here are upper "
        "bounds of an idle machine's). Held-out r: Pearson correlation of learned vs "
        "true return over 40 held-out noise rollouts (2 per level, other env seeds).",
        "",
        "| env | preset | n | BC s | rollouts s | reward s | total s | val pair acc "
        "| held-out Pearson r (min-max) | Spearman |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for env_id in DEMOS:
        for preset in PRESETS:
            rs = [r for r in live if r["env_id"] == env_id and r["preset"] == preset]
            if not rs:
                lines.append(f"| {env_id} | {preset} | 0 (not run) | | | | | | | |")
                continue
            t = lambda k, rs=rs: med([r["times_s"][k] for r in rs])  # noqa: E731
            pr = [r["pearson"] for r in rs]
            lines.append(
                f"| {env_id} | {preset} | {len(rs)} | {t('bc'):.1f} | {t('rollouts'):.1f} | "
                f"{t('reward'):.1f} | **{t('total'):.1f}** | "
                f"{med([r['pair_accuracy']['val'] for r in rs]):.3f} | "
                f"**{med(pr):.3f}** ({min(pr):.3f}-{max(pr):.3f}) | "
                f"{med([r['spearman'] for r in rs]):.3f} |"
            )
    old = [r for r in every if not current(r)]
    why = {"improved": "earlier defaults of the improved preset (the 2x256 MLP reward, the "
                       "linear one with weight decay 1e-4, weight decay 0.1 with "
                       "epsilon-greedy noise, then OU noise with the +1 offset on Hopper, "
                       "before the absorbing rule)",
           "drex": "the baseline preset before it took D-REX's released-code options "
                   "(short rollouts left out, shared pairs, weight decay 1e-4 on every "
                   "parameter)"}  # fmt: skip
    for preset in PRESETS:
        n = sum(r["preset"] == preset for r in old)
        if n:
            lines += ["", f"{n} earlier fits in results/fit.jsonl were made with "
                      f"{why[preset]} and are not in the table."]  # fmt: skip
    rerun = len(fresh) - len(live)
    if rerun:
        lines += ["", f"{rerun} earlier runs of fits in the table (same preset, knobs and "
                  "seed) are left out of it: each row takes the last run."]  # fmt: skip
    lines.append(END)
    return "\n".join(lines)


def write_report() -> None:
    path = HERE / "RESULTS.md"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    block = report()
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", action="store_true", help="only rewrite RESULTS.md")
    a = ap.parse_args()
    if not a.report:
        run()
    write_report()
    sys.exit(0)
