"""The training half of gym-drex: D-REX reward learning, as the paper's pipeline (needs torch).

Read :func:`gym_drex.fit.pipeline.fit` top to bottom: its four stages are one module each,
:mod:`~gym_drex.fit.bc` (behaviour cloning), :mod:`~gym_drex.fit.noise` and
:mod:`~gym_drex.fit.rollouts` (noise injection), :mod:`~gym_drex.fit.preferences`
(automatic ranking and the loss) and :mod:`~gym_drex.fit.reward_net` (reward learning),
which :mod:`~gym_drex.fit.offset` ends with the reward's constant. Each stage function
takes the :class:`~gym_drex.fit.config.FitConfig`, whose ``method`` is the preset's
table of constants (:mod:`~gym_drex.fit.config`); none has defaults of its own.
:mod:`~gym_drex.fit.checks` refuses what a fit cannot learn from (fewer than 100 demo
transitions, say) and words the warnings; :mod:`~gym_drex.fit.export` writes the ONNX
file, :mod:`~gym_drex.fit.card` card.json and report.json, and
:mod:`~gym_drex.fit.report` the metrics and the plot.

``gym_drex.fit`` is both this package and the public function ``gym_drex.fit(demos,
...)``: the package's module object is callable and forwards to
:func:`gym_drex.fit.pipeline.fit`. A subpackage named ``fit`` would otherwise replace a
plain ``gym_drex.fit`` function the moment it is imported (Python binds a submodule to
its parent's attribute), and the layout (docs/architecture.md) names the folder ``fit/``.

Importing this package (and :mod:`~gym_drex.fit.config`) loads no torch, so
``gym-drex fit --help`` stays fast.

Example:
    >>> import gym_drex
    >>> callable(gym_drex.fit), gym_drex.fit.pipeline.fit.__name__
    (True, 'fit')
"""

from __future__ import annotations

import sys
import types
from typing import Any

from gym_drex.fit._mujoco import MujocoWarning
from gym_drex.fit.checks import FitWarning

__all__ = ["FitWarning", "MujocoWarning", "require_torch"]


def require_torch() -> None:
    """Raise an ImportError naming the extra to install when torch is missing.

    Example:
        >>> require_torch() is None  # torch and onnx are installed here
        True
    """
    import importlib.util

    for name in ("torch", "onnx"):
        if importlib.util.find_spec(name) is None:
            raise ImportError(
                f"gym-drex's training half needs {name}: pip install 'gym-drex[train]'"
            )


class _CallablePackage(types.ModuleType):
    """This package's module type: calling it calls :func:`gym_drex.fit.pipeline.fit`."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        require_torch()
        from gym_drex.fit.pipeline import fit

        return fit(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:  # `gym_drex.fit.pipeline` before its import
        if name.startswith("__"):
            raise AttributeError(name)
        import importlib

        try:
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


sys.modules[__name__].__class__ = _CallablePackage
