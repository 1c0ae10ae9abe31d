"""Results files of the benchmark scripts: JSON lines that survive a stop.

Every script here appends one line per finished run and skips, on a rerun, the runs
it finds. A script stopped in the middle of a write leaves a torn last line: reading
skips it, and the next append starts on a fresh line so its record stays whole. (The
grid runner, ``gym-drex bench``, does the same for its results file.)

    python benchmarks/fit_variance.py ...   # imports this module from its own folder
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

# Appends as the grid runner does: on a fresh line after a torn one, flushed to disk.
from gym_drex.training.bench import append_line as append_row

__all__ = ["read_rows", "append_row"]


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
