"""Shared fixtures: tiny ONNX reward models and a temporary model store.

* ``make_onnx(**kwargs) -> Path`` writes ``reward = tanh(w . obs + b)`` with full
  gym-drex metadata (kwargs of :func:`gym_drex.testing.make_linear_model`).
* ``cheetah_model``: such a model for HalfCheetah-v5 (obs_dim 17).
* ``model_store``: ``$GYM_DREX_HOME`` pointed at a temporary folder; ``.add(...)``
  writes a model folder into the user store, ``.register()`` registers what is there
  and unregisters it again after the test.

With ``GYM_DREX_CI=1`` (set by ``.ci/run``, which installs every extra) a test that
skips fails instead, so a broken extra or an unregistered bundled model cannot turn
tests into silent skips. Doctests whose examples are all marked ``+SKIP`` still skip.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from gym_drex.testing import make_linear_model, write_model_folder

REPO_ROOT = Path(__file__).resolve().parents[1]


def _fail_a_skip(report) -> None:
    """Under GYM_DREX_CI=1, turn a skip (not an xfail) into a failure."""
    if (report.skipped and os.environ.get("GYM_DREX_CI") == "1"
            and not hasattr(report, "wasxfail")):  # fmt: skip
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = f"skipped under GYM_DREX_CI=1, where nothing should skip: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    if not isinstance(item, pytest.DoctestItem):  # all-+SKIP doctests may skip
        _fail_a_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield  # a module-level importorskip skips the module while collecting
    _fail_a_skip(outcome.get_result())


@pytest.fixture
def make_onnx(tmp_path):
    """Factory: ``make_onnx(name="m.onnx", **make_linear_model_kwargs) -> Path``."""
    counter = iter(range(10**6))

    def make(name: str | None = None, **kwargs) -> Path:
        return make_linear_model(tmp_path / (name or f"model{next(counter)}.onnx"), **kwargs)

    return make


@pytest.fixture
def cheetah_model(make_onnx) -> Path:
    """A tiny HalfCheetah-v5 reward model (obs_dim 17, no action input)."""
    return make_onnx("cheetah.onnx", env_id="HalfCheetah-v5", obs_dim=17)


class ModelStore:
    """A temporary user model store (``$GYM_DREX_HOME``) for one test."""

    def __init__(self, home: Path) -> None:
        self.home = home
        self.models_dir = home / "models"
        self.models_dir.mkdir(parents=True)
        self.registered: list[str] = []

    def add(self, folder: str = "cheetah", **kwargs) -> Path:
        """Write a model folder into the store (kwargs of ``write_model_folder``)."""
        return write_model_folder(self.models_dir / folder, **kwargs)

    def register(self) -> list[str]:
        """Register the store's models; they are unregistered after the test."""
        from gym_drex import store
        from gym_drex.registration import register_models

        # Only this store's ids: the bundled models are registered too, but they are
        # not the test's to unregister.
        mine = {e.id for e in store.find_models(source="user")}
        ids = [i for i in register_models() if i in mine]
        self.registered += ids
        return ids

    @property
    def env(self) -> dict[str, str]:
        """Environment variables for a subprocess that should see this store."""
        env = dict(os.environ)
        env["GYM_DREX_HOME"] = str(self.home)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(REPO_ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])]
        )
        return env


@pytest.fixture
def model_store(tmp_path, monkeypatch):
    """A temporary, empty user model store via a monkeypatched ``GYM_DREX_HOME``."""
    home = tmp_path / "drex-home"
    monkeypatch.setenv("GYM_DREX_HOME", str(home))
    # Subprocesses (SubprocVecEnv workers) must import this checkout's gym_drex.
    monkeypatch.setenv(
        "PYTHONPATH",
        os.pathsep.join([str(REPO_ROOT), *([os.environ["PYTHONPATH"]] if os.environ.get(
            "PYTHONPATH") else [])]),
    )
    store = ModelStore(home)
    yield store
    for env_id in store.registered:
        gym.registry.pop(env_id, None)
    # Re-register whatever the real store holds, in case a test shadowed it.
    from gym_drex.registration import register_models

    monkeypatch.undo()
    register_models()


@pytest.fixture
def python() -> str:
    """The interpreter running the tests, for subprocess tests."""
    return sys.executable
