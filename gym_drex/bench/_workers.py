"""Set-up shared by the worker processes of :mod:`gym_drex.bench`.

Both pools, the grid's (:func:`gym_drex.bench.grid.run_grid`) and the PPO tries'
(:func:`gym_drex.bench.train.train_policy` with ``workers``), start their workers
with :func:`init_local_worker`; Ray tasks run :func:`init_worker` (Ray manages their
life itself). A module of its own, so that the grid and the trainer share it without
importing each other.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import warnings

__all__ = ["init_worker", "init_local_worker"]


def init_worker() -> None:
    """One torch thread in this process (PPO and the fit are faster so on small machines),
    and warnings printed as one line each, once.

    Example:
        >>> init_worker()
        >>> import torch; torch.get_num_threads()
        1
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    warnings.showwarning = _one_line  # a worker's log is read by people


def _one_line(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """Print a warning as one line, ``<Category>: <message>``, without the source line
    Python adds (MuJoCo repeats its notices for every env a cell makes: each is shown
    once a process)."""
    text = f"{category.__name__}: {message}"
    if text not in _SHOWN:
        _SHOWN.add(text)
        print(text, file=sys.stderr if file is None else file)


_SHOWN: set[str] = set()


def _exit_with_parent(parent: int, every_s: float = 2.0) -> None:
    """End this process soon after ``parent`` is gone.

    A pool worker whose grid process was killed (SIGTERM, SIGKILL, a lost session)
    would otherwise train its cell to the end: hours of CPU whose result nobody can
    write, since only the parent appends to the results file. A daemon thread polls
    the parent pid; ``os._exit`` skips cleanup, which is safe because a worker writes
    nothing but its model folder, and a rerun refits that cell.
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(3)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def init_local_worker(parent: int) -> None:
    """Initializer of a local pool's workers: :func:`init_worker`, and an exit soon
    after the process ``parent`` (the pool's owner) is gone.

    Example:
        >>> # a pool's initializer, with initargs=(os.getpid(),) from the pool's owner
        >>> init_local_worker(os.getppid())
    """
    init_worker()
    _exit_with_parent(parent)
