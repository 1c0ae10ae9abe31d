"""The wheel carries the pretrained models and works outside the source tree.

Builds the wheel from this checkout (hatchling, via ``pip wheel``), checks its size and
contents (of each model only what the runtime reads: model.onnx and card.json),
installs it with ``--no-deps --no-index`` into a fresh virtual environment and makes
``gym_drex:DREX-HalfCheetah-v0`` there from another directory. The fresh venv
borrows the dependencies (gymnasium, numpy, onnxruntime, ...) of the interpreter
running the tests through a ``.pth`` file: a plain path line in a ``.pth`` file is
appended to ``sys.path`` without the ``.pth`` files of that folder being processed, so
an editable install of this checkout there stays invisible, and the venv's own
site-packages (the installed wheel) comes first.
"""

from __future__ import annotations

import importlib.util
import json
import os
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
MAX_WHEEL_BYTES = 1024 * 1024  # 1 MB: the code and, per model, model.onnx and card.json
MODEL_FILES = ("card.json", "model.onnx")  # what the runtime reads; demos and reports stay
BUNDLED = sorted(p.name for p in (REPO_ROOT / "models").iterdir() if (p / "card.json").is_file())


pytestmark = pytest.mark.expensive  # pip builds a wheel and installs it in a venv

def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, **kw)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from this checkout (no network when hatchling is installed)."""
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", str(out), "-q"]
    if importlib.util.find_spec("hatchling") is not None:
        cmd.append("--no-build-isolation")  # else pip fetches hatchling into an isolated env
    _run([*cmd, str(REPO_ROOT)], cwd=out)
    (path,) = out.glob("gym_drex-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with only the wheel installed; dependencies borrowed via a .pth."""
    root = tmp_path_factory.mktemp("venv") / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", str(root)])
    py = root / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"])
    purelib = Path(purelib.stdout.strip())
    deps = [
        *site.getsitepackages(),
        *([site.getusersitepackages()] if site.ENABLE_USER_SITE else []),
    ]
    (purelib / "_gym_drex_test_deps.pth").write_text("\n".join(deps) + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
          "--no-index", str(wheel)])  # fmt: skip
    return root


def _clean_env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["GYM_DREX_HOME"] = str(tmp_path / "empty-home")  # no user models
    return env


def test_wheel_is_small_and_carries_the_models(wheel):
    assert wheel.stat().st_size < MAX_WHEEL_BYTES, f"{wheel.name}: {wheel.stat().st_size} bytes"
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        assert BUNDLED, "no models/ folder with a card.json in the checkout"
        shipped = sorted(n.removeprefix("gym_drex/models/") for n in names
                         if n.startswith("gym_drex/models/"))  # fmt: skip
        assert shipped == [f"{m}/{f}" for m in BUNDLED for f in MODEL_FILES]
        assert "gym_drex/models/halfcheetah/model.onnx" in names
        card = json.loads(zf.read("gym_drex/models/halfcheetah/card.json"))
        assert card["id"] == "DREX-HalfCheetah-v0"
        assert "gym_drex/__init__.py" in names and "gym_drex/bench/grid.py" in names
    # nothing that is not meant to ship
    junk = [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".tmp"))
            or n.startswith(("tests/", "benchmarks/", "runs/", "scratch/"))]  # fmt: skip
    assert not junk
    assert not [n for n in names if n.startswith("models/")]  # only under gym_drex/


def test_installed_wheel_makes_the_env_from_anywhere(venv, tmp_path):
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    code = (
        "import json, sys\n"
        "import gymnasium as gym\n"
        "env = gym.make('gym_drex:DREX-HalfCheetah-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "obs, r, term, trunc, info = env.step(env.action_space.sample())\n"
        "import gym_drex\n"
        "spec = gym.spec('DREX-HalfCheetah-v0')\n"
        "print(json.dumps({'file': gym_drex.__file__, 'reward': float(r),\n"
        "    'model': str(spec.kwargs['reward_model']), 'torch': 'torch' in sys.modules,\n"
        "    'obs': list(obs.shape),\n"
        "    'ids': sorted(i for i in gym.registry if i.startswith('DREX-'))}))\n"
    )  # fmt: skip
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    proc = _run([str(py), "-c", code], cwd=cwd, env=_clean_env(tmp_path))
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    venv_dir = venv.resolve()
    assert Path(out["file"]).resolve().is_relative_to(venv_dir), out["file"]
    assert Path(out["model"]).resolve().is_relative_to(venv_dir), out["model"]
    assert not out["torch"], "the runtime half imported torch"
    assert out["obs"] == [17] and isinstance(out["reward"], float)
    assert "DREX-HalfCheetah-v0" in out["ids"] and "DREX-Hopper-v0" in out["ids"]


def test_installed_cli_lists_the_bundled_models(venv, tmp_path):
    exe = venv / ("Scripts/gym-drex.exe" if os.name == "nt" else "bin/gym-drex")
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    out = _run([str(exe), "models", "list"], cwd=cwd, env=_clean_env(tmp_path)).stdout
    rows = [line for line in out.splitlines() if line.startswith("DREX-HalfCheetah-v0")]
    assert rows and "bundled" in rows[0], out
    info = _run([str(exe), "models", "info", "DREX-HalfCheetah-v0"], cwd=cwd,
                env=_clean_env(tmp_path)).stdout  # fmt: skip
    (files,) = [line for line in info.splitlines() if line.strip().startswith("files:")]
    assert "card.json" in files and "model.onnx" in files and "demos.npz" not in files, info
