"""The sections of a benchmark report (see :mod:`gym_drex.bench.report`), and its plot.

Each section function appends markdown lines for one table to ``lines``, from a
:class:`Data` (the finished rows grouped by env, budget, variant and noise type, with
the planned cells). The source paper's values the tables print beside ours are here:
:data:`PAPER_TABLE2`, :data:`PAPER_TABLE3` and :data:`PAPER_COST_MIN`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gym_drex._format import atomic_write

__all__ = [
    "PAPER_TABLE2", "PAPER_TABLE3", "PAPER_COST_MIN", "Data", "score", "budget", "table2",
    "table3", "table_cost", "table_fidelity", "missing", "table_selected", "table_ppo_tries",
    "next_section", "plot",
]  # fmt: skip

#: The source paper's Table 2 (ground-truth return of PPO on the learned reward):
#: demonstrator avg/max, D-REX avg/max/std, and the improved method's avg/max/std.
PAPER_TABLE2: dict[str, dict[str, dict[str, float]]] = {
    "Hopper": {
        "demonstrator": {"avg": 1020, "max": 1508},
        "drex": {"avg": 2072, "max": 3023, "std": 1574},
        "improved": {"avg": 2079, "max": 3307, "std": 940},
    },
    "HalfCheetah": {
        "demonstrator": {"avg": 711, "max": 844},
        "drex": {"avg": 1584, "max": 1809, "std": 128},
        "improved": {"avg": 2060, "max": 2323, "std": 110},
    },
}

#: The source paper's Table 3 (improved method by noise type): avg and std.
PAPER_TABLE3: dict[str, dict[str, dict[str, float]]] = {
    "Hopper": {
        "epsilon": {"avg": 2079, "std": 940},
        "gaussian": {"avg": 676, "std": 456},
        "ou": {"avg": 13, "std": 12},
    },
    "HalfCheetah": {
        "epsilon": {"avg": 2060, "std": 110},
        "gaussian": {"avg": 493, "std": 189},
        "ou": {"avg": 1220, "std": 938},
    },
}

#: The paper's cost claims, in minutes: its method ("under 20 minutes for reward and
#: policy") and the original D-REX code ("about 1 hour").
PAPER_COST_MIN = {"improved": 20.0, "original": 60.0}

#: Goals of the benchmark issue: improved / demonstrator average, and std/mean.
_GOAL_RATIO = {"HalfCheetah": 5.0, "Hopper": 2.5}
_PAPER_CV = {"HalfCheetah": 0.05, "Hopper": 0.45}

_VARIANTS = ("improved", "drex", "oracle")
_VARIANT_NAMES = {
    "improved": "improved",
    "drex": "baseline D-REX",
    "oracle": "oracle (true reward)",
}
_NOISES = ("epsilon", "gaussian", "ou")
_PHASES = ("bc", "rollouts", "reward", "export")


def _table2_noise(variant: str) -> str | None:
    """The noise type of a variant's Table 2 cells: its preset's own (None: oracle)."""
    if variant == "oracle":
        return None
    from gym_drex.fit.config import METHODS

    return METHODS[variant].noise


def _paper_key(env_id: str) -> str | None:
    base = env_id.split(":", 1)[-1].split("-", 1)[0]
    return base if base in PAPER_TABLE2 else None


def score(row: dict[str, Any]) -> float:
    """A cell's score: the mean true return of its evaluation episodes.

    Example:
        >>> score({"train": {"eval": {"true_mean": 812}}})
        812.0
    """
    return float(row["train"]["eval"]["true_mean"])


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0, "avg": None, "max": None, "std": None, "cv": None}
    std = float(v.std(ddof=1)) if v.size > 1 else None
    avg = float(v.mean())
    cv = None if std is None or avg <= 0 else std / avg  # no spread ratio of a mean <= 0
    return {"n": int(v.size), "avg": avg, "max": float(v.max()), "std": std, "cv": cv}


def _num(x: float | None, digits: int = 0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:,.{digits}f}".replace(",", "")


def _ratio(a: float | None, b: float | None) -> float | None:
    """``a / b``, or None where it has no meaning (a missing value, or ``b <= 0``)."""
    if a is None or b is None or b <= 0:
        return None
    return a / b


def _n_text(n: int, planned: int | None) -> str:
    if n == 0:
        return "n = 0 (not run)" if not planned else f"n = 0 of {planned} (not run)"
    if planned and planned != n:
        return f"{n} of {planned}"
    return str(n)


def budget(steps: int) -> str:
    """A PPO budget as the tables print it.

    Example:
        >>> budget(1_000_000), budget(200_000), budget(256)
        ('1M', '200k', '256')
    """
    if steps >= 1_000_000 and steps % 1_000_000 == 0:
        return f"{steps // 1_000_000}M"
    if steps >= 1000 and steps % 1000 == 0:
        return f"{steps // 1000}k"
    return str(steps)


def _median(values: Iterable[float | None]) -> float | None:
    v = [float(x) for x in values if x is not None]
    return float(np.median(v)) if v else None


def _table(header: Sequence[str], rows: Iterable[Sequence[str]], align: str = "") -> list[str]:
    align = align or "l" + "r" * (len(header) - 1)
    sep = ["---:" if a == "r" else "---" for a in align]
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(sep) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


class Data:
    """The rows grouped the ways the tables need, with the planned cells."""

    def __init__(self, rows: list[dict[str, Any]], planned: set[tuple[str, str, str, int, int]]):
        self.rows = rows
        # (env, budget) -> (variant, noise) -> [rows]
        self.groups: dict[tuple[str, int], dict[tuple[str, str | None], list]] = defaultdict(
            lambda: defaultdict(list)
        )
        for r in rows:
            noise = None if r["variant"] == "oracle" else r.get("noise")
            self.groups[(r["env_id"], int(r["timesteps"]))][(r["variant"], noise)].append(r)
        # planned: (env, variant, noise or "-", seed, budget)
        self.planned_count: dict[tuple[str, int, str, str | None], int] = defaultdict(int)
        for env, variant, noise, _seed, steps in planned:
            n = None if noise == "-" else noise
            self.planned_count[(env, steps, variant, n)] += 1
            _ = self.groups[(env, steps)]  # a planned env shows even with no rows
        for g in self.groups.values():
            for rs in g.values():
                rs.sort(key=lambda r: r["seed"])

    def sections(self) -> list[tuple[str, int]]:
        return sorted(self.groups, key=lambda k: (k[0], k[1]))

    def planned(self, env: str, steps: int, variant: str, noise: str | None) -> int | None:
        return self.planned_count.get((env, steps, variant, noise)) or None

    def demo_returns(self, env: str) -> list[float]:
        """The demonstrator's returns for ``env`` (from any fitted cell; they share demos)."""
        for r in self.rows:
            fit = r.get("fit") or {}
            if r["env_id"] == env and fit.get("demo_returns"):
                return [float(x) for x in fit["demo_returns"]]
        return []

    def label(self, env: str, steps: int) -> str:
        budgets = {s for e, s in self.groups if e == env}
        return env if len(budgets) == 1 else f"{env} ({budget(steps)} steps)"


def table2(d: Data, lines: list[str]) -> None:
    """Section 1: the Table 2 analogue, one table per env and budget, with the goals."""
    lines += ["## 1. Table 2 analogue: ground-truth return of PPO on each reward", ""]
    lines += [
        f"Each method uses its preset's noise type (improved: {_table2_noise('improved')}, "
        f"baseline D-REX: {_table2_noise('drex')}; the paper used epsilon-greedy for both, "
        "see docs/deviations.md); the other noise types are in Table 3. A cell's "
        "score is the mean true return of its evaluation episodes on the standard base "
        "env; avg / max / std are over seeds (std with ddof 1). Ratios are against the "
        "demonstrator's average (blank where that average is not positive); std/mean is "
        "blank where the mean is not positive.",
        "",
    ]
    for env, steps in d.sections():
        g = d.groups[(env, steps)]
        pk = _paper_key(env)
        paper = PAPER_TABLE2.get(pk or "", {})
        demos = d.demo_returns(env)
        ds = _stats(demos)
        some = next((rs[0] for rs in g.values() if rs), None)
        episodes = some["train"]["eval"]["episodes"] if some else None
        lines += [f"### {d.label(env, steps)}", ""]
        lines.append(
            f"PPO budget {budget(steps)} steps per seed"
            + (f", {episodes} evaluation episodes per seed." if episodes else ".")
        )
        lines.append("")
        header = ["", "n", "avg", "max", "std", "std/mean", "avg / demo avg",
                  "paper avg", "paper max", "paper std", "paper avg / demo avg"]  # fmt: skip
        body = []
        pd = paper.get("demonstrator", {})
        body.append(["demonstrator", f"{ds['n']} episodes" if ds["n"] else "n = 0 (no fitted cell)",
                     _num(ds["avg"]), _num(ds["max"]), "", "", "",
                     _num(pd.get("avg")), _num(pd.get("max")), "", ""])  # fmt: skip
        for variant in _VARIANTS:
            noise = _table2_noise(variant)
            rs = g.get((variant, noise), [])
            s = _stats([score(r) for r in rs])
            pv = paper.get(variant, {})
            body.append([
                _VARIANT_NAMES[variant],
                _n_text(s["n"], d.planned(env, steps, variant, noise)),
                _num(s["avg"]), _num(s["max"]), _num(s["std"]), _num(s["cv"], 2),
                _num(_ratio(s["avg"], ds["avg"]), 2),
                _num(pv.get("avg")), _num(pv.get("max")), _num(pv.get("std")),
                _num(_ratio(pv.get("avg"), pd.get("avg")), 2),
            ])  # fmt: skip
        lines += _table(header, body)
        lines.append("")
        imp_planned = d.planned(env, steps, "improved", _table2_noise("improved"))
        lines += _goals(env, g, ds, pk, imp_planned)
    lines.append("")


def _goals(env: str, g: dict, ds: dict, pk: str | None, imp_planned: int | None) -> list[str]:
    imp = _stats([score(r) for r in g.get(("improved", _table2_noise("improved")), [])])
    base = _stats([score(r) for r in g.get(("drex", _table2_noise("drex")), [])])
    if not imp["n"] and not imp_planned:  # the grid runs no improved cell: nothing to judge
        return ["- no improved cells here: the goals are judged where they ran", ""]
    out = []
    if pk in _GOAL_RATIO:
        ratio = _ratio(imp["avg"], ds["avg"])
        out.append(f"- improved / demonstrator: {_num(ratio, 2)}x, goal >= {_GOAL_RATIO[pk]}x: "
                   + _verdict(None if ratio is None else ratio >= _GOAL_RATIO[pk]))  # fmt: skip
    if pk in _PAPER_CV:
        cv = imp["cv"]
        out.append(
            f"- improved std/mean across seeds: {_num(cv, 3)}, goal below the paper's "
            f"{_PAPER_CV[pk]}: "
            + ("**not met** (the mean is not positive)" if imp["n"] > 1 and imp["avg"] <= 0
               else _verdict(None if cv is None else cv < _PAPER_CV[pk]))  # fmt: skip
        )
    if imp["n"] and base["n"]:
        better = imp["avg"] > base["avg"]
        # The goal is "beats the baseline on the mean, or ties it with lower variance":
        # a tie is a gap no larger than the baseline's std across seeds.
        gap = abs(imp["avg"] - base["avg"])
        tie_lower_var = (
            not better and imp["std"] is not None and base["std"] is not None
            and gap <= (base["std"] or 0) and imp["std"] < base["std"]
        )  # fmt: skip
        out.append(f"- improved {_num(imp['avg'])} vs baseline {_num(base['avg'])} on the mean: "
                   + ("met (higher mean)" if better else
                      f"met: a lower mean, but a tie (the gap, {_num(gap)}, is within the "
                      f"baseline's std across seeds, {_num(base['std'])}) with a lower std "
                      f"({_num(imp['std'])})" if tie_lower_var
                      else "**not met**"))  # fmt: skip
    elif pk:
        out.append("- improved vs baseline: not decidable yet (a variant has no finished seed)")
    return out + ([""] if out else [])


def _verdict(ok: bool | None) -> str:
    return "not decidable yet" if ok is None else ("met" if ok else "**not met**")


def table3(d: Data, lines: list[str]) -> None:
    """Section 2: the Table 3 analogue (noise types), where a grid ran other types."""
    lines += ["## 2. Table 3 analogue: noise type (improved preset)", ""]
    pairs = {(v, n) for (_e, _s, v, n) in d.planned_count}
    pairs |= {k for g in d.groups.values() for k in g}
    if not any(v in ("improved", "drex") and n != _table2_noise(v) for v, n in pairs):
        # e.g. a grid of fit knobs at the presets' noise: no comparison to show
        lines += ["No cell here uses another noise type than its preset's (improved: "
                  f"{_table2_noise('improved')}); `benchmarks/grids/table3.toml` runs the "
                  "comparison.", ""]  # fmt: skip
        return
    lines += [
        f"True return over seeds per noise type; the {_table2_noise('improved')} rows are "
        "Table 2's improved cells. Baseline D-REX rows appear only where a grid ran the "
        "baseline with another noise type.",
        "",
    ]
    header = ["env", "variant", "noise", "n", "avg", "std", "std/mean", "paper avg", "paper std"]
    body = []
    for env, steps in d.sections():
        g = d.groups[(env, steps)]
        paper = PAPER_TABLE3.get(_paper_key(env) or "", {})
        noises = list(_NOISES) + sorted({n for (_v, n) in g if n is not None and n not in _NOISES})
        for variant in ("improved", "drex"):
            for noise in noises:
                rs = g.get((variant, noise), [])
                planned = d.planned(env, steps, variant, noise)
                if variant == "drex" and (noise == _table2_noise("drex") or not (rs or planned)):
                    continue  # the baseline's own cells are in Table 2
                s = _stats([score(r) for r in rs])
                pv = paper.get(noise, {}) if variant == "improved" else {}
                body.append([d.label(env, steps), _VARIANT_NAMES[variant], noise,
                             _n_text(s["n"], planned), _num(s["avg"]), _num(s["std"]),
                             _num(s["cv"], 2), _num(pv.get("avg")),
                             _num(pv.get("std"))])  # fmt: skip
    lines += _table(header, body, "lllrrrrrr")
    lines.append("")


def table_cost(d: Data, lines: list[str]) -> None:
    """Section 3: fit and PPO time per group of cells, against the paper's claims."""
    lines += ["## 3. Cost", ""]
    lines += [
        f"The paper reports under {PAPER_COST_MIN['improved']:.0f} minutes for reward and "
        f"policy with its method and about {PAPER_COST_MIN['original'] / 60:.0f} hour with "
        "the original D-REX code. Below: medians over the cells of a group, in minutes "
        "(steps/s: PPO training steps per second of wall time), "
        "on the machine named (one PPO worker per core, one torch thread each).",
        "",
    ]
    header = ["env", "budget", "variant", "host", "n", "fit",
              *(f"fit: {p}" for p in _PHASES), "PPO train", "eval", "fit + train",
              "vs 20 min", "vs 1 hour", "PPO steps/s"]  # fmt: skip
    body = []
    sources: dict[str, set[str]] = defaultdict(set)
    for env, steps in d.sections():
        g = d.groups[(env, steps)]
        for variant in _VARIANTS:
            by_host: dict[str, list] = defaultdict(list)
            for (v, _n), rs in g.items():
                if v == variant:
                    for r in rs:
                        h = r.get("host") or {}
                        by_host[f"{h.get('node', '?')} ({h.get('cpus', '?')} CPUs)"].append(r)
            for host, rs in sorted(by_host.items()):
                fits = [(r.get("fit") or {}).get("times_s") or {} for r in rs]
                fit_total = _median(f.get("total") for f in fits)
                phases = [_median(f.get(p) for f in fits) for p in _PHASES]
                train = _median(r["train"].get("times_s", {}).get("train") for r in rs)
                ev = _median(r["train"].get("times_s", {}).get("eval") for r in rs)
                both = _median(
                    ((r.get("fit") or {}).get("times_s") or {}).get("total", 0.0)
                    + r["train"].get("times_s", {}).get("train", 0.0)
                    for r in rs
                )
                sps = _median(r["train"].get("steps_per_s") for r in rs)
                for r in rs:
                    sources[env].add(_ppo_source(r["train"].get("ppo") or {}))

                def m(s: float | None) -> str:
                    return _num(None if s is None else s / 60, 2)

                vs20 = _ratio(both, PAPER_COST_MIN["improved"] * 60)
                vs60 = _ratio(both, PAPER_COST_MIN["original"] * 60)
                body.append([env, budget(steps), _VARIANT_NAMES[variant], host, str(len(rs)),
                             m(fit_total) if variant != "oracle" else "—",
                             *(m(p) if variant != "oracle" else "—" for p in phases),
                             m(train), m(ev), m(both),
                             f"{_num(vs20, 2)}x", f"{_num(vs60, 2)}x", _num(sps)])  # fmt: skip
    if body:
        lines += _table(header, body, "llll" + "r" * (len(header) - 4))
    else:
        lines.append("No finished cells.")
    lines += ["", "PPO settings (the same for every variant of an env):", ""]
    for env in sorted(sources):
        lines.append(f"- {env}: " + "; ".join(sorted(sources[env])))
    lines.append("")


def _ppo_source(ppo: dict) -> str:
    """Where a cell's PPO settings came from, with the grid's overrides spelled out."""
    source = str(ppo.get("source", "?"))
    overrides = ppo.get("overrides") or {}
    if overrides:
        source += ": " + ", ".join(f"{k} = {v!r}" for k, v in sorted(overrides.items()))
    return source


def table_fidelity(d: Data, lines: list[str]) -> None:
    """Section 4: the reward fidelity of every fitted cell."""
    lines += ["## 4. Reward fidelity per fitted cell", ""]
    lines += [
        "Pair accuracy of the reward net on its training and validation preference pairs; "
        "Pearson and Spearman correlation of learned vs true return on held-out noise "
        "rollouts; the learned and true return of the trained policy's evaluation episodes.",
        "",
    ]
    header = ["cell", "budget", "pair acc. train", "pair acc. val", "pearson", "spearman",
              "policy true return", "policy learned return"]  # fmt: skip
    body = []
    for r in sorted(d.rows, key=lambda r: (r["env_id"], r["timesteps"], r["cell"])):
        fit = r.get("fit")
        if not fit:
            continue
        acc = fit.get("pair_accuracy") or {}
        learned = r["train"]["eval"].get("learned_returns")
        body.append([f"`{r['cell']}`", budget(int(r["timesteps"])), _num(acc.get("train"), 3),
                     _num(acc.get("val"), 3), _num(fit.get("pearson"), 3),
                     _num(fit.get("spearman"), 3), _num(score(r)),
                     _num(float(np.mean(learned)) if learned else None, 1)])  # fmt: skip
    lines += _table(header, body) if body else ["No fitted cells have finished."]
    lines.append("")


def next_section(lines: list[str]) -> int:
    """The number of the next optional section (they follow the five fixed ones).

    Example:
        >>> next_section(["# Report", "## 1. Table 2", "## 2. Table 3"])
        3
    """
    return 1 + sum(1 for x in lines if x.startswith("## ") and x[3:4].isdigit())


def _section_rows(d: Data, lines: list[str], key: str, title: str, intro: str) -> list:
    """The rows whose train record has ``key``, sorted by env, budget and cell; when
    there are any, a numbered section's heading and opening paragraph are added."""
    rows = [r for r in d.rows if r["train"].get(key)]
    if rows:
        lines += [f"## {next_section(lines)}. {title}", "", intro, ""]
    return sorted(rows, key=lambda r: (r["env_id"], r["timesteps"], r["cell"]))


def table_selected(d: Data, lines: list[str]) -> None:
    """Cells trained with policy selection: the final policy beside the kept one."""
    rows = _section_rows(
        d, lines, "eval_selected", "The policy kept by its training reward",
        "These cells also scored the policy on the reward PPO trained on (the learned "
        "one; the true one for the oracle) during training and kept the best; no true "
        "reward chose it. Both policies are evaluated on the true reward, with the same "
        "episodes. The tables above use the final policy.",
    )  # fmt: skip
    if not rows:
        return
    header = ["cell", "budget", "final policy", "kept: step", "kept: training-reward return",
              "kept policy", "checks"]  # fmt: skip
    body, by_group = [], defaultdict(lambda: ([], []))
    for r in rows:
        sel, kept = r["train"]["selection"], r["train"]["eval_selected"]["true_mean"]
        body.append([f"`{r['cell']}`", budget(int(r["timesteps"])), _num(score(r)),
                     f"{sel['best_step']:,}", _num(sel["best_mean"], 1), _num(kept),
                     f"{len(sel['history'])} x {sel['episodes']} episodes"])  # fmt: skip
        noise = None if r["variant"] == "oracle" else r.get("noise")
        final, chosen = by_group[(r["env_id"], int(r["timesteps"]), r["variant"], noise)]
        final.append(score(r))
        chosen.append(float(kept))
    lines += _table(header, body)
    lines += ["", "Averages over seeds (std/mean; multiple of the demonstrator's average):", ""]
    avg_rows = []
    for (env, steps, variant, noise), (final, chosen) in sorted(
        by_group.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2], str(kv[0][3]))
    ):
        demos = d.demo_returns(env)
        demo = float(np.mean(demos)) if demos else None
        cells = []
        for values in (final, chosen):
            st = _stats(values)
            notes = [f"{x:.2f}" for x in (st["cv"],) if x is not None]
            notes += [f"{x:.2f}x" for x in (_ratio(st["avg"], demo),) if x is not None]
            cells.append(_num(st["avg"]) + (f" ({'; '.join(notes)})" if notes else ""))
        avg_rows.append([d.label(env, steps), variant + (f" ({noise})" if noise else ""),
                         str(len(final)), *cells])  # fmt: skip
    lines += _table(["env", "variant", "seeds", "final policy", "kept policy"], avg_rows,
                    align="llrrr")  # fmt: skip
    lines.append("")


def table_ppo_tries(d: Data, lines: list[str]) -> None:
    """Cells that tried several PPO runs: each run's scores and true returns."""
    intro = ("These cells trained several PPO runs and kept the one whose kept policy "
             "rescored best on the training reward, on starts no check used; the tables "
             "above use that run. Every run's true returns are shown for the record: they "
             "were computed after the choice and did not enter it.")  # fmt: skip
    rows = _section_rows(d, lines, "ppo_tries", "PPO runs tried", intro)
    if not rows:
        return
    body = []
    for r in rows:
        tries = r["train"]["ppo_tries"]
        for t in tries["tried"]:
            body.append([f"`{r['cell']}`", str(t["seed"]), _num(t["score"], 1),
                         _num(t.get("rescore"), 1), _num(t["true_mean"]),
                         _num(t["true_mean_selected"]),
                         "kept" if t["seed"] == tries["kept_seed"] else ""])  # fmt: skip
    lines += _table(["cell", "PPO seed", "training-reward score", "rescore (other starts)",
                     "final policy", "kept policy", "run"], body, align="lrrrrrl")  # fmt: skip
    lines.append("")


def missing(d: Data, planned: set, grid_notes: list[str], lines: list[str]) -> None:
    """Section 5: the planned cells without a result, and where the plan came from."""
    lines += ["## 5. Planned cells without a result", ""]
    done = {(r["cell"], int(r["timesteps"])) for r in d.rows}
    todo = sorted(
        (f"{env}/{variant}/{noise}/seed{seed}", steps)
        for env, variant, noise, seed, steps in planned
        if (f"{env}/{variant}/{noise}/seed{seed}", steps) not in done
    )
    if not planned:
        lines.append("No grid file was found, so the planned cells are unknown; the tables "
                     "show the n of what has finished.")  # fmt: skip
    elif not todo:
        lines.append(f"None: all {len(planned)} planned cells have finished.")
    else:
        lines.append(f"{len(todo)} of {len(planned)} planned cells have no result yet:")
        lines.append("")
        lines += [f"- `{c}` ({budget(s)} steps)" for c, s in todo]
    lines += [""] + grid_notes
    lines.append("")



def plot(d: Data, path: Path) -> None:
    """The report's PNG: every seed's true return per variant and env, written to ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    sections = d.sections()
    n = max(1, len(sections))
    fig, axes = plt.subplots(1, n, figsize=(max(5.0, 4.2 * n), 4.2), squeeze=False)
    for ax, (env, steps) in zip(axes[0], sections, strict=False):
        g = d.groups[(env, steps)]
        keys = [(v, _table2_noise(v)) for v in _VARIANTS]
        extra = set(g) | {(v, n) for (e, st, v, n) in d.planned_count if (e, st) == (env, steps)}
        keys += sorted((k for k in extra if k not in keys), key=lambda k: (k[0], k[1] or ""))
        for i, (variant, noise) in enumerate(keys):
            ys = [score(r) for r in g.get((variant, noise), [])]
            if ys:
                ax.bar(i, float(np.mean(ys)), width=0.6, color=f"C{i}", alpha=0.35)
                jitter = np.linspace(-0.12, 0.12, len(ys)) if len(ys) > 1 else [0.0]
                ax.scatter(i + np.asarray(jitter), ys, color=f"C{i}", s=22, zorder=3)
            else:
                ax.text(
                    i,
                    0.03,
                    "n = 0\n(not run)",
                    ha="center",
                    va="bottom",
                    fontsize=8,
                    transform=ax.get_xaxis_transform(),
                )
        labels = [variant if noise == _table2_noise(variant)
                  else f"{variant}\n{noise}" for variant, noise in keys]  # fmt: skip
        labels = [lab.replace("drex", "D-REX") for lab in labels]
        ax.set_xticks(range(len(keys)), labels, fontsize=8)
        demos = d.demo_returns(env)
        if demos:
            ax.axhline(float(np.mean(demos)), color="k", ls="--", lw=1, label="demonstrator avg")
            ax.legend(loc="best", fontsize=8)
        ax.set_title(d.label(env, steps), fontsize=10)
        ax.set_ylabel("true return (per seed)")
        ax.axhline(0, color="0.7", lw=0.6)
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=90)
    plt.close(fig)

