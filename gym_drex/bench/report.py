"""``gym-drex bench --report``: tables and plots from the grid's results files.

:func:`write_report` reads one or more results JSONL files (one line per finished
cell, see :mod:`gym_drex.bench.results`) and writes a markdown report with

1. a Table 2 analogue per env (demonstrator, baseline D-REX, improved, oracle) with
   the source paper's values beside ours,
2. a Table 3 analogue (noise types, improved preset) with the paper's values,
3. the cost (fit phases, fit + train wall time per cell, PPO steps/s and settings),
4. the reward fidelity of every fitted cell,
5. the planned cells that have no result yet,
6. where cells kept the policy that scored best on their training reward, that
   policy's true return beside the final one's, and each PPO run they tried,
7. the lines left out of the tables (superseded), with the reason,

and one PNG per report: the true return of every seed per variant and env, with the
demonstrator's average as a line. Every planned variant is shown with its number of
seeds, ``n = 0 (not run)`` where none has finished; nothing missing is left out. The
tables show exactly the lines the grid takes as done (see
:func:`~gym_drex.bench.results.done_cells`).

Statistics: a cell's score is the mean true return of its evaluation episodes; "avg",
"max" and "std" are over the seeds of a variant (std with ddof 1, blank for one seed).
The sections themselves are in :mod:`gym_drex.bench._report_sections`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from gym_drex._format import atomic_write
from gym_drex.bench import _report_sections as sections
from gym_drex.bench._report_sections import PAPER_COST_MIN, PAPER_TABLE2, PAPER_TABLE3
from gym_drex.bench.grid_file import Cell, Grid, load_grid
from gym_drex.bench.results import config_matches, read_results

__all__ = ["PAPER_TABLE2", "PAPER_TABLE3", "PAPER_COST_MIN", "write_report"]


def _read_rows(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """Every complete cell line of the results files, in the order read."""
    rows = []
    for row in read_results(paths, keep_all=True):
        try:  # every key the tables read off every line
            ok = all(isinstance(row[k], str) for k in ("cell", "variant", "env_id"))
            ok = ok and all(isinstance(row[k], int) for k in ("timesteps", "seed"))
            ev = row["train"]["eval"]
            float(ev["true_mean"]), int(ev["episodes"])
        except (KeyError, TypeError, ValueError):
            continue  # not a cell line
        if ok:
            rows.append(row)
    if not rows:
        names = ", ".join(f"`{p}`" for p in paths)
        raise ValueError(f"{names} should hold finished cell lines of gym-drex bench; "
                         f"none was found")  # fmt: skip
    settings = sorted({str(r.get("ppo", "zoo"))
                       + (f" {json.dumps(r['ppo_kwargs'], sort_keys=True)}"
                          if r.get("ppo_kwargs") else "") for r in rows})  # fmt: skip
    if len(settings) > 1:  # the tables key cells by env/variant/noise/seed/budget only
        raise ValueError(f"the results mix PPO settings ({', '.join(settings)}); "
                         "report each grid's results file on its own")  # fmt: skip
    return rows


def _last_per_cell(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (cell, budget): the last one read wins (later in a file, or in a
    later file), as in :func:`~gym_drex.bench.results.read_results`."""
    last: dict[tuple[str, int], dict[str, Any]] = {}
    for row in rows:
        key = (str(row["cell"]), int(row["timesteps"]))
        last.pop(key, None)
        last[key] = row
    return list(last.values())


def _find_grids(paths: Sequence[Path], names: Iterable[str]) -> tuple[list, list[str]]:
    """Grid files named by the results, looked for beside them and in ../grids/; the
    grids, and a note for each name without a grid file that loads."""
    grids, notes = [], []
    for name in sorted(set(names)):
        errors = []
        for p in paths:
            candidates = (p.parent / f"{name}.toml", p.parent.parent / "grids" / f"{name}.toml")
            found = next((c for c in candidates if c.is_file()), None)
            if found is not None:
                try:
                    grids.append(load_grid(found, check_envs=False))
                    break
                except ValueError as e:
                    errors.append(f"`{found}` does not load: {e}")
        else:
            notes.append(f"`{name}`: " + ("; ".join(errors) if errors else "no grid file found"))
    return grids, notes


def _fingerprint(grid: Grid, cell: Cell) -> str | None:
    """The cell's fingerprint, or None where its demos file is not on this machine (a
    report can be rendered from results alone)."""
    try:
        return grid.fingerprint(cell)
    except OSError:
        return None


def _preset_config(row: dict[str, Any]) -> dict[str, Any] | None:
    """The fit config the row's cell gets from its preset today (no ``[fit]`` table), or
    None where that cannot be worked out (an unknown variant, noise or env)."""
    try:
        cell = Cell(str(row["env_id"]), str(row["variant"]), row.get("noise"), int(row["seed"]))
        grid = Grid(name="", envs=[cell.env_id], variants=[cell.variant], noise=[],
                    seeds=[cell.seed], timesteps=1, demos={})  # fmt: skip
        return grid.fit_config(cell)
    except (KeyError, TypeError, ValueError):  # a row or preset it cannot read: not compared
        return None


class _Plan:
    """The cells the grids plan, keyed by (cell key, budget), with each one's fit
    config and fingerprint: what a line must match to count (see :meth:`why_not`)."""

    def __init__(self, grids: list[Grid]) -> None:
        self.names = {g.name for g in grids}
        self.configs: dict[tuple[str, int], dict[str, Any] | None] = {}
        self.prints: dict[tuple[str, int], str | None] = {}
        self.by: dict[tuple[str, int], str] = {}
        self.cells = {(c.env_id, c.variant, c.noise or "-", c.seed, g.timesteps)
                      for g in grids for c in g.cells()}  # fmt: skip
        for g in grids:
            for c in g.cells():
                key, config, fp = (c.key, g.timesteps), g.fit_config(c), _fingerprint(g, c)
                if key in self.by and (self.configs[key], self.prints[key]) != (config, fp):
                    # The tables key cells by env/variant/noise/seed/budget: two runs of
                    # one key cannot share a row, and judging one grid's lines by the
                    # other's settings would list them as superseded.
                    raise ValueError(
                        f"grids `{self.by[key]}` and `{g.name}` both plan the cell "
                        f"`{c.key}`, with different fit configs, demos or evaluation; "
                        "report each grid's results file on its own"
                    )
                self.configs[key], self.prints[key], self.by[key] = config, fp, g.name

    def config(self, row: dict[str, Any]) -> dict[str, Any] | None:
        """The fit config a line should have: its planned cell's, else (a fitted cell
        no grid here plans) its preset's today."""
        key = (row["cell"], int(row["timesteps"]))
        if key in self.configs:
            return self.configs[key]
        return _preset_config(row) if row.get("fit") else None

    def why_not(self, row: dict[str, Any]) -> str | None:
        """Why a line is out of the tables (None: it is in), as ``done_cells`` judges
        it, so the tables show exactly the lines the grid would take as done."""
        key = (row["cell"], int(row["timesteps"]))
        if not config_matches(row, self.config(row)):
            return "config"
        fp = self.prints.get(key)
        if fp is not None and row.get("fingerprint") != fp:
            return "fingerprint"
        if row.get("grid") in self.names and key not in self.by:
            return "unplanned"
        return None


def _superseded(rows: list[tuple[dict[str, Any], str]], plan: _Plan, lines: list[str]) -> None:
    if not rows:
        return
    lines += [f"## {sections.next_section(lines)}. Superseded results", "",
              "Not in the tables above, and not taken as done by their grid: fitted with "
              "another config than the grid's cell has now (an earlier preset, or a row of "
              "an earlier version), run with other grid settings or demos (another "
              "fingerprint), or no longer planned by their grid.", "",
              "| cell | true return | why (then -> now) |", "|---|---:|---|"]  # fmt: skip
    for r, why in sorted(rows, key=lambda t: (t[0]["cell"], str(t[0].get("finished", "")))):
        key = (r["cell"], int(r["timesteps"]))
        if why == "config":
            text = _config_change((r.get("fit") or {}).get("config") or {}, plan.config(r) or {})
        elif why == "fingerprint":
            text = (f"grid settings or demos changed: fingerprint {r.get('fingerprint')} -> "
                    f"{plan.prints.get(key)}")  # fmt: skip
        else:
            text = f"not planned by grid `{r.get('grid')}` now"
        lines.append(f"| `{r['cell']}` | {sections.score(r):.1f} | {text} |")
    lines.append("")


def _config_change(then: dict[str, Any], now: dict[str, Any]) -> str:
    """How a recorded fit config differs from the one a cell has now."""
    absent = sorted(k for k in now if k not in then)
    if absent:
        return f"fit config of an earlier version (no {', '.join(absent)})"
    changed = [f"{k} {then[k]} -> {now[k]}" for k in sorted(now) if then[k] != now[k]]
    return ", ".join(changed)


def _header(names: list[str], rows: list[dict], paths: list[Path], png: Path) -> list[str]:
    hosts = sorted({f"{(r.get('host') or {}).get('node', '?')} "
                    f"({(r.get('host') or {}).get('cpus', '?')} CPUs)" for r in rows})  # fmt: skip
    versions = sorted({json.dumps(r["train"].get("versions", {}), sort_keys=True) for r in rows})
    lines = [f"# Benchmark report: {', '.join(names) or 'no finished cells'}", "",
             f"Generated by `gym-drex bench --report` from {len(rows)} finished cell(s) in "
             + ", ".join(f"`{p.name}`" for p in paths) + ".", "",
             f"- machines: {', '.join(hosts) or '—'}"]  # fmt: skip
    for v in versions:
        vd = json.loads(v)
        if vd:
            lines.append("- versions: " + ", ".join(f"{k} {vd[k]}" for k in sorted(vd)))
    return lines + ["", f"![true return per variant]({png.name})", ""]


def _planned_grids(paths: list[Path], names: list[str], grids) -> tuple[list[Grid], list[str]]:
    """The grids whose cells are planned, and notes on where they came from."""
    notes: list[str] = []
    if grids is None:
        found, missing = _find_grids(paths, names)
        if missing:
            notes.append("Planned cells unknown for " + "; ".join(missing) + ".")
    else:
        found = [g if isinstance(g, Grid) else load_grid(g, check_envs=False) for g in grids]
    if found:
        notes.append("Planned cells from: " + ", ".join(
            f"`{g.name}` ({len(g.cells())} cells, {sections.budget(g.timesteps)} steps)"
            for g in found))  # fmt: skip
    return found, notes


def write_report(
    paths: str | os.PathLike | Iterable[str | os.PathLike],
    out_dir: str | os.PathLike | None = None,
    *,
    grids: Iterable[Any] | None = None,
) -> Path:
    """Render results files into a markdown report and a PNG; returns the report's path.

    ``paths`` are results JSONL files (a missing file is an error; a torn last line is
    skipped), all run with the same PPO settings (a grid's ``ppo`` key). The report is
    ``REPORT-<grid>.md`` when every line comes from one grid, else ``report.md``,
    written with its plot ``<report>-returns.png`` into ``out_dir``
    (default: the first results file's folder). The planned cells come from ``grids``
    (:class:`~gym_drex.bench.grid_file.Grid` objects or grid files) or, by default,
    from the grid files named by the results, looked for beside them and in
    ``../grids/``. Lines the grid would not take as done (another fit config,
    fingerprint, or a cell it no longer plans) are listed as superseded instead.

    Example:
        >>> import json, tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> row = {"cell": "Hopper-v5/oracle/-/seed0", "grid": "g", "env_id": "Hopper-v5",
        ...        "variant": "oracle", "noise": None, "seed": 0, "timesteps": 1000,
        ...        "fit": None, "wall_s": 9.0, "host": {"node": "vm", "cpus": 2},
        ...        "train": {"eval": {"episodes": 2, "true_mean": 812.0,
        ...                           "learned_returns": None},
        ...                  "times_s": {"train": 8.0, "eval": 1.0}, "steps_per_s": 125.0,
        ...                  "ppo": {"source": "rl-zoo3"}}}
        >>> _ = (d / "g.jsonl").write_text(json.dumps(row) + "\\n")
        >>> out = write_report([d / "g.jsonl"])
        >>> out.name, (d / "REPORT-g-returns.png").is_file()
        ('REPORT-g.md', True)
        >>> "n = 0 (not run)" in out.read_text()
        True
    """
    paths = [Path(paths)] if isinstance(paths, (str, os.PathLike)) else [Path(p) for p in paths]
    if not paths:
        raise ValueError("`paths` should name at least one results file")
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"results file not found: {p}")
    rows = _read_rows(paths)
    names = sorted({str(r.get("grid", "")) for r in rows if r.get("grid")})
    found, grid_notes = _planned_grids(paths, names, grids)
    plan = _Plan(found)
    judged = [(r, plan.why_not(r)) for r in rows]
    data = sections.Data(_last_per_cell(r for r, why in judged if why is None), plan.cells)

    out_dir = Path(out_dir) if out_dir is not None else paths[0].parent
    stem = f"REPORT-{names[0]}" if len(names) == 1 else "report"
    md_path, png_path = out_dir / f"{stem}.md", out_dir / f"{stem}-returns.png"
    lines = _header(names, data.rows, paths, png_path)
    for section in (sections.table2, sections.table3, sections.table_cost,
                    sections.table_fidelity):  # fmt: skip
        section(data, lines)
    sections.missing(data, plan.cells, grid_notes, lines)
    sections.table_selected(data, lines)
    sections.table_ppo_tries(data, lines)
    _superseded([(r, why) for r, why in judged if why is not None], plan, lines)

    sections.plot(data, png_path)
    with atomic_write(md_path, "w") as f:
        f.write("\n".join(lines).rstrip() + "\n")
    return md_path
