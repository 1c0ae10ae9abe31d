"""Run a script of this checkout in a subprocess, as a reader runs it from a shell."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def run_checkout_script(
    script: Path, *args: str, cwd: Path, env: dict[str, str] | None = None, timeout: float = 300
) -> str:
    """Run ``python script *args`` in ``cwd`` and return its stdout; fail with its output.

    The subprocess gets one torch/BLAS thread, this checkout's ``gym_drex`` first on
    ``PYTHONPATH`` (SubprocVecEnv workers import it too) and ``env`` on top of the
    current environment.
    """
    full = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    full["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), full.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        env=full,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, (
        f"{script.name} {' '.join(args)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    return proc.stdout
