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


def append_row(path: str | os.PathLike, row: dict[str, Any]) -> None:
    """Append ``row`` as one JSON line to ``path`` (made with its folder if needed),
    on a fresh line after a torn one, flushed to disk before returning.

    Example:
        >>> import pathlib, tempfile
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text('{"a": 1}\\n{"a": ')  # a stop while writing
        >>> append_row(p, {"a": 2})
        >>> read_rows(p)
        [{'a': 1}, {'a': 2}]
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+b") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps(row) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())
