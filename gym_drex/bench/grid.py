"""``gym-drex bench``: run a grid of envs x reward variants x noise types x seeds.

Each cell fits a reward (``improved`` or ``drex`` preset; none for ``oracle``), trains
PPO on it (:func:`gym_drex.bench.train.train_policy`) and evaluates on the true
reward. A finished cell appends one JSON line to the results file, written by the
parent process only, flushed and fsynced; a rerun skips cells already there, so a
grid stopped at any moment continues where it left off.

Executors: ``local`` (a process pool, one torch thread per worker) and ``ray``
(the same cell function as Ray tasks, so the grid scales to a cluster unchanged).

The grid file and its cells are :mod:`gym_drex.bench.grid_file`; the results file is
:mod:`gym_drex.bench.results`. Their public names are importable from here too.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

from gym_drex.bench._workers import init_local_worker, init_worker
from gym_drex.bench.grid_file import Cell, Grid, load_grid
from gym_drex.bench.results import (
    append_line,
    config_matches,
    done_cells,
    read_results,
    record_path,
    repository_root,
)

__all__ = [
    "run_grid", "run_cell", "Grid", "Cell", "load_grid", "done_cells", "config_matches",
    "read_results", "append_line",
]  # fmt: skip


def run_cell(
    cell: Cell, grid: Grid, workdir: str, ppo_workers: int = 1, base: str | None = None
) -> dict[str, Any]:
    """Fit (unless oracle), train PPO and evaluate one cell; returns its JSON line.

    The fitted model goes to ``workdir/models/<cell key>``; the line records its path
    relative to ``base`` (default: the grid file's repository, see
    :func:`~gym_drex.bench.results.repository_root`). ``ppo_workers`` runs that many
    of the cell's ``ppo_tries`` at once, one process each (the result is the same as
    one after another).

    Example:
        >>> import tempfile
        >>> g = Grid(name="doc", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
        ...          seeds=[0], timesteps=64, demos={}, eval_episodes=1, ppo="sb3",
        ...          ppo_kwargs={"n_steps": 32, "batch_size": 32})
        >>> line = run_cell(g.cells()[0], g, tempfile.mkdtemp())
        >>> line["cell"], line["train"]["eval"]["episodes"]
        ('Pendulum-v1/oracle/-/seed0', 1)
    """
    init_worker()
    from gym_drex.bench.train import Target, train_policy

    t0 = time.perf_counter()
    base = str(repository_root(grid.root)) if base is None else base
    fit_info, target = None, Target(cell.env_id, None, cell.env_id, {})
    if cell.variant != "oracle":
        out = Path(workdir) / "models" / cell.key.replace("/", "__")
        fit_info = _fit_cell(cell, grid, out, record_path(out, base))
        target = Target(cell.env_id, str(out), cell.env_id, {})
    record = train_policy(target, timesteps=grid.timesteps, seed=cell.seed,
                          eval_episodes=grid.eval_episodes, ppo=grid.ppo,
                          ppo_kwargs=grid.ppo_kwargs or None, ppo_tries=grid.ppo_tries,
                          workers=ppo_workers)  # fmt: skip
    if fit_info is not None:
        record["reward_model"] = fit_info["model_dir"]
    return {
        "cell": cell.key,
        "grid": grid.name,
        "env_id": cell.env_id,
        "variant": cell.variant,
        "noise": cell.noise,
        "seed": cell.seed,
        "timesteps": grid.timesteps,
        "ppo": grid.ppo,
        **({"ppo_kwargs": grid.ppo_kwargs} if grid.ppo_kwargs else {}),
        "fingerprint": grid.fingerprint(cell),
        "fit": fit_info,
        "train": record,
        "wall_s": round(time.perf_counter() - t0, 1),
        "host": {"node": platform.node(), "cpus": os.cpu_count()},
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _fit_cell(cell: Cell, grid: Grid, out: Path, recorded: str) -> dict[str, Any]:
    """Fit the cell's reward into ``out``; the line's ``fit`` entry (``model_dir`` is
    ``recorded``)."""
    from gym_drex.fit.pipeline import fit

    r = fit(grid.demos_path(cell.env_id), config=grid.config(cell), out_dir=out,
            force=True).report  # fmt: skip
    return {"model_dir": recorded, "times_s": r["times_s"],
            "pair_accuracy": r["pair_accuracy"], "pearson": r["held_out"]["pearson"],
            "spearman": r["held_out"]["spearman"], "demo_returns": r["demo_returns"],
            "idle": r["idle"], "config": r["config"],
            **({"warnings": r["warnings"]} if r.get("warnings") else {})}  # fmt: skip


def _done_message(line: dict[str, Any]) -> str:
    """One progress line for a finished cell: the kept policy's true return first.

    With PPO tries, the cell keeps a policy by its training reward, so the line leads
    with it and gives the final policy's beside it; printing only the final one would
    misreport a cell whose last checkpoint fell.
    """
    train = line["train"]
    final = train["eval"]["true_mean"]
    head = f"done {line['cell']} in {line['wall_s']} s: "
    if "eval_selected" not in train:
        return head + f"true return {final:.1f}"
    kept = train["eval_selected"]["true_mean"]
    return head + f"true return {kept:.1f} (kept), {final:.1f} (final)"


def run_grid(
    grid: Grid,
    results: str | os.PathLike,
    *,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    workdir: str | os.PathLike = "runs",
    log=None,
    ppo_workers: int = 1,
) -> list[dict[str, Any]]:
    """Run every cell not yet in ``results``; returns the lines written now.

    ``workers`` cells run at once; each runs ``ppo_workers`` of its PPO tries
    (``ppo_tries``) at once, so a grid with two tries a cell can use two cores per
    cell (``workers=1, ppo_workers=2`` on two cores: each cell finishes in about the
    time of one PPO run). ``workers`` (None: the core count) is the local pool's size;
    on Ray without ``address`` it is the CPUs Ray is started with, and each cell asks
    for ``min(ppo_workers, ppo_tries)`` of them, so ``workers`` CPUs run
    ``workers // min(ppo_workers, ppo_tries)`` cells at once.

    A cell that fails is logged and does not stop the others; their lines are still
    written, and a :class:`RuntimeError` naming the failed cells is raised at the end
    (a rerun retries exactly those). An interrupt cancels the cells not yet started.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> g = Grid(name="doc", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
        ...          seeds=[0], timesteps=64, demos={}, eval_episodes=1, ppo="sb3",
        ...          ppo_kwargs={"n_steps": 32, "batch_size": 32})
        >>> [line["cell"] for line in run_grid(g, d / "r.jsonl", workers=1, workdir=d)]
        ['Pendulum-v1/oracle/-/seed0']
        >>> run_grid(g, d / "r.jsonl", workers=1, workdir=d)  # done: nothing runs again
        []
    """
    if executor not in ("local", "ray"):
        raise ValueError(f"`executor` should be 'local' or 'ray'. Received {executor!r}")
    from gym_drex.bench.train import check_positive_int

    check_positive_int(ppo_workers, "ppo_workers")
    if workers is not None:
        check_positive_int(workers, "workers")
    results = Path(results)
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    done = done_cells(results, timesteps=grid.timesteps, fingerprints=prints, configs=configs)
    todo = [c for c in grid.cells() if c.key not in done]
    log = log or (lambda msg: None)
    log(f"{len(todo)} of {len(grid.cells())} cells to run")
    if not todo:
        return []
    # Absolute, and the base of recorded paths fixed here: a Ray worker's folder may differ.
    args = (str(Path(workdir).resolve()), ppo_workers, str(repository_root(grid.root)))
    written: list[dict[str, Any]] = []
    failed: dict[str, BaseException] = {}

    def finish(cell: Cell, line: dict[str, Any] | None, exc: BaseException | None) -> None:
        if exc is not None:
            failed[cell.key] = exc
            log(f"FAILED {cell.key}: {type(exc).__name__}: {exc}")
            return
        append_line(results, line)
        written.append(line)
        log(_done_message(line))

    run = _run_local if executor == "local" else _run_ray
    run(todo, grid, args, finish, workers=workers, address=address)
    if failed:
        names = ", ".join(failed)
        raise RuntimeError(
            f"{len(failed)} of {len(todo)} cells failed ({names}); the {len(written)} that "
            f"finished are in {results}. Rerun to retry the failed ones."
        ) from next(iter(failed.values()))
    return written


def _run_local(todo: list[Cell], grid: Grid, args: tuple, finish, *, workers: int | None,
               address: str | None) -> None:  # fmt: skip
    """The cells on a local process pool; ``finish(cell, line, error)`` for each."""
    import concurrent.futures as cf
    import multiprocessing as mp

    n = min(len(todo), workers or max(1, os.cpu_count() or 1))
    pool = cf.ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"),
                                  initializer=init_local_worker,
                                  initargs=(os.getpid(),))  # fmt: skip
    try:
        futures = {pool.submit(run_cell, c, grid, *args): c for c in todo}
        for fut in cf.as_completed(futures):
            try:
                line = fut.result()
            except Exception as e:  # reported at the end; the rest go on
                finish(futures[fut], None, e)
            else:
                finish(futures[fut], line, None)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_ray(todo: list[Cell], grid: Grid, args: tuple, finish, *, workers: int | None,
             address: str | None) -> None:  # fmt: skip
    """The cells as Ray tasks (Ray started here unless it already runs, and then
    stopped); ``finish(cell, line, error)`` for each."""
    try:
        import ray
    except ImportError as e:
        raise ImportError("`executor` 'ray' needs Ray: pip install 'gym-drex[ray]'") from e
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False)
    cpus = min(args[1], grid.ppo_tries)
    remote = ray.remote(num_cpus=cpus, max_retries=0)(run_cell)
    pending = {remote.remote(c, grid, *args): c for c in todo}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    line = ray.get(ref)
                except Exception as e:
                    finish(cell, None, e)
                else:
                    finish(cell, line, None)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
