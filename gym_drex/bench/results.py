"""A grid's results file: one JSON line per finished cell, appended, and read back.

Only the grid's parent process appends (:func:`append_line`), flushed and fsynced;
a stop in the middle of a write leaves a torn last line that readers skip. A cell
counts as done (:func:`done_cells`) when a line has its key, its PPO budget, its
fingerprint and its fit config (:func:`config_matches`), so changing any of them
reruns the cell instead of taking an old result for it.

The rows are the 1.0 format: the fit config as :class:`~gym_drex.fit.config.FitConfig`
records it, paths relative to the repository. Rows of earlier versions are the
benchmarks' business (``benchmarks/results_io.py`` upgrades them); here they simply
do not match.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["done_cells", "config_matches", "read_results", "append_line", "record_path",
           "repository_root"]


def done_cells(
    results: str | os.PathLike,
    *,
    timesteps: int | None = None,
    fingerprints: dict[str, str] | None = None,
    configs: dict[str, dict[str, Any] | None] | None = None,
) -> set[str]:
    """Keys of the cells already in a results file (a torn last line is ignored).

    With ``timesteps``, only lines run with that PPO budget count, so a grid whose
    budget was changed reruns its cells instead of taking the old ones as done. With
    ``fingerprints`` (cell key -> :meth:`~gym_drex.bench.grid_file.Grid.fingerprint`),
    only lines with that fingerprint count (the evaluation, PPO settings or demos
    file changed otherwise). With ``configs`` (cell key ->
    :meth:`~gym_drex.bench.grid_file.Grid.fit_config`), only fitted lines whose
    recorded fit config matches count (:func:`config_matches`).

    Example:
        >>> import json, tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text(json.dumps({"cell": "E/oracle/-/seed0", "timesteps": 256,
        ...                              "fingerprint": "ab"}) + "\\n" + '{"cell": "E/orac')
        >>> done_cells(p), done_cells(p, timesteps=1000)
        ({'E/oracle/-/seed0'}, set())
        >>> done_cells(p, fingerprints={"E/oracle/-/seed0": "cd"})
        set()
        >>> done_cells("/nonexistent.jsonl")
        set()
    """
    keys = set()
    for row in read_results([results], keep_all=True, missing_ok=True):
        cell = row["cell"]
        if timesteps is not None and row.get("timesteps") != timesteps:
            continue
        if fingerprints is not None and row.get("fingerprint") != fingerprints.get(cell):
            continue
        if configs is not None and not config_matches(row, configs.get(cell)):
            continue
        keys.add(cell)
    return keys


def config_matches(row: dict[str, Any], config: dict[str, Any] | None) -> bool:
    """Whether a results line was fitted with ``config`` (a
    :meth:`~gym_drex.bench.grid_file.Grid.fit_config` dict): its recorded fit config
    has every field of ``config`` at the same value. Oracle lines (``config`` None)
    always match; a line that records no config, or lacks a field, does not.

    Example:
        >>> row = {"fit": {"config": {"seed": 0, "offset": "floor"}}}
        >>> config_matches(row, {"seed": 0, "offset": "floor"}), config_matches(row, None)
        (True, True)
        >>> config_matches(row, {"seed": 0, "offset": "lifted"})
        False
        >>> config_matches(row, {"seed": 0, "offset": "floor", "still_pose": False})
        False
    """
    if config is None:
        return True
    recorded = (row.get("fit") or {}).get("config")
    if not isinstance(recorded, dict):
        return False
    return all(k in recorded and recorded[k] == v for k, v in config.items())


def read_results(
    paths: Iterable[str | os.PathLike], *, keep_all: bool = False, missing_ok: bool = False
) -> list[dict[str, Any]]:
    """All complete lines of one or more results files, later duplicates winning
    (with ``keep_all``, every line in the order read, duplicates included). A line is
    complete when it is a JSON object with a string ``cell``.

    Example:
        >>> read_results([])
        []
        >>> read_results(["/nonexistent.jsonl"], missing_ok=True)
        []
    """
    rows: dict[str, dict[str, Any]] = {}
    every: list[dict[str, Any]] = []
    for p in paths:
        if missing_ok and not Path(p).exists():
            continue
        try:
            text = Path(p).read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"results file {str(p)!r} should be UTF-8 JSON lines: {e}") from None
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by a stop; the cell simply runs again
            if isinstance(row, dict) and isinstance(row.get("cell"), str):
                rows[row["cell"] + "@" + str(row.get("grid", ""))] = row
                every.append(row)
    return every if keep_all else list(rows.values())


def append_line(results: str | os.PathLike, line: dict[str, Any]) -> None:
    """Append ``line`` as one JSON line to ``results`` (made with its folder if needed),
    flushed to disk before returning. A stop in the middle of an earlier write leaves a
    torn last line: the record starts on a fresh line, and readers skip the torn one.

    Example:
        >>> import pathlib, tempfile
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text('{"a": 1}\\n{"a": ')  # a stop while writing
        >>> append_line(p, {"a": 2})
        >>> p.read_text().splitlines()
        ['{"a": 1}', '{"a": ', '{"a": 2}']
    """
    results = Path(results)
    results.parent.mkdir(parents=True, exist_ok=True)
    with open(results, "a+b") as f:
        # A stop in the middle of a write leaves a torn last line without its
        # newline; start on a fresh line so the new record is not glued to it.
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps(line) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())


def record_path(path: str | os.PathLike, base: str | os.PathLike) -> str:
    """``path`` as a results row records it: relative to ``base`` (the repository of
    the grid file, see :func:`repository_root`) in POSIX form when it lies inside it,
    else absolute.

    Example:
        >>> record_path("/repo/runs/g/models/m", "/repo")
        'runs/g/models/m'
        >>> record_path("/tmp/m", "/repo")
        '/tmp/m'
    """
    p, b = Path(os.path.abspath(path)), Path(os.path.abspath(base))
    try:
        return p.relative_to(b).as_posix()
    except ValueError:
        return str(p)


def repository_root(folder: str | os.PathLike) -> Path:
    """The repository ``folder`` is in (the nearest folder above it, itself included,
    that holds ``.git``), or the current folder when it is in none.

    Example:
        >>> import tempfile
        >>> repository_root(tempfile.mkdtemp()) == Path.cwd()
        True
    """
    folder = Path(os.path.abspath(folder))
    for p in (folder, *folder.parents):
        if (p / ".git").exists():
            return p
    return Path.cwd()
