"""``gym-drex bench GRID.toml``: run a resumable experiment grid; ``--report`` renders it."""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``bench`` verb.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> build_parser().parse_args(["bench", "g.toml"]).executor
        'local'
    """
    p = sub.add_parser(
        "bench",
        help="run a grid of envs x variants x noise types x seeds (fit + PPO + eval)",
        description="Each finished cell appends one JSON line to the results file; a rerun "
        "skips finished cells, so a stopped grid continues where it left off.",
    )
    p.add_argument("grid", nargs="?", help="grid TOML file (see benchmarks/grids/)")
    p.add_argument("-r", "--results", default=None,
                   help="results JSONL (default: next to the grid, <grid>.jsonl)")  # fmt: skip
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool, or Ray tasks (default: local)")  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="parallel cells (default: cores)")
    p.add_argument("--ppo-workers", type=int, default=1, metavar="N",
                   help="for grids with ppo_tries > 1: run N of a cell's PPO runs at once "
                   "(one process each; default: 1)")  # fmt: skip
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.add_argument("--workdir", default="runs", help="where fitted models go (default: runs)")
    p.add_argument("--report", nargs="+", default=None, metavar="RESULTS",
                   help="render tables and plots from results files instead of running; "
                   "with GRID, its cells are the planned ones (default: the grid files "
                   "named by the results, beside them or in ../grids/)")  # fmt: skip
    p.add_argument(
        "--report-dir",
        default=None,
        help="where --report writes (default: the first results file's folder)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``gym-drex bench``.

    Example:
        >>> from gym_drex.cli import build_parser
        >>> run(build_parser().parse_args(["bench"]))
        Traceback (most recent call last):
        ...
        ValueError: GRID is required unless --report is given
    """
    from gym_drex.fit import require_torch
    from gym_drex.fit._mujoco import mujoco_warnings_once

    if args.report:
        from gym_drex.bench.report import write_report

        grids = [args.grid] if args.grid else None  # the planned cells, when given
        toml = [r for r in args.report if str(r).endswith(".toml")]
        if toml:  # `--report R.jsonl g.toml`: nargs="+" took the grid as a results file
            raise ValueError(f"--report takes results JSONL files; {toml[0]!r} is a grid "
                             f"file: give it before --report (gym-drex bench GRID --report "
                             f"RESULTS)")  # fmt: skip
        with mujoco_warnings_once():  # reading a grid makes its envs once
            out = write_report(args.report, args.report_dir, grids=grids)
        print(f"wrote {out}")
        return 0
    if not args.grid:
        raise ValueError("GRID is required unless --report is given")
    require_torch()
    from pathlib import Path

    from gym_drex.bench.grid import load_grid, run_grid

    with mujoco_warnings_once():
        grid = load_grid(args.grid)
    results = args.results or str(Path(args.grid).with_suffix(".jsonl"))
    if Path(results).is_dir():
        raise ValueError(f"--results should be a JSONL file to append to. Received "
                         f"{results!r}, a folder")  # fmt: skip

    def log(msg: str) -> None:
        print(f"[bench {grid.name}] {msg}", file=sys.stderr, flush=True)

    try:
        lines = run_grid(grid, results, executor=args.executor, workers=args.workers,
                         address=args.address, workdir=args.workdir, log=log,
                         ppo_workers=args.ppo_workers)  # fmt: skip
    except KeyboardInterrupt:
        print(f"gym-drex bench: interrupted; the cells that finished are in {results}. "
              "Rerun the same command to continue.", file=sys.stderr)  # fmt: skip
        return 130
    except RuntimeError as e:  # some cells failed; the others' lines were written
        print(f"gym-drex bench: error: {e}", file=sys.stderr)
        return 1
    print(f"{len(lines)} cells finished; results in {results}")
    return 0
