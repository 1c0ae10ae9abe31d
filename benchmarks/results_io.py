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
from gym_drex.bench.grid import append_line as append_row

__all__ = ["read_rows", "append_row", "onnx_file", "model_sha256"]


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
    from gym_drex._format import MODEL_FILENAME

    path = Path(path)
    return path / MODEL_FILENAME if path.is_dir() else path


def model_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a model's ``.onnx`` file (a folder or the file itself): the key a
    result row records so a rebuilt model is never mistaken for the old one.

    Example:
        >>> len(model_sha256("models/hopper"))  # doctest: +SKIP
        64
    """
    from gym_drex.store import sha256_file

    return sha256_file(onnx_file(path))
