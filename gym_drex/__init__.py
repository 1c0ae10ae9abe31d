"""gym-drex: reward functions learned from demonstrations, served as Gymnasium envs.

Importing the package registers one ``DREX-<Env>-v<k>`` id per reward model found in
the bundled ``models/`` folder and in the user's model store. The runtime half
(:class:`RewardModel`, the wrappers, registration) needs only gymnasium, numpy and
onnxruntime; the training half (:func:`fit`, :class:`FitConfig`) imports torch lazily,
on first use.

Example:
    >>> import gymnasium as gym
    >>> import gym_drex
    >>> gym_drex.__version__
    '1.0.0'
"""

from __future__ import annotations

from typing import Any

__version__ = "1.0.0"

# `gym_drex.fit` is the fit/ package, whose module object is callable (see its docstring):
# `gym_drex.fit(demos, ...)` runs the pipeline, importing torch on the call only.
from gym_drex import fit  # noqa: E402
from gym_drex.registration import make_env, register_models  # noqa: E402

__all__ = [
    "__version__",
    "Demonstrations",
    "RewardModel",
    "LearnedRewardWrapper",
    "LearnedRewardVectorWrapper",
    "make_env",
    "register_models",
    "fit",
    "FitConfig",
    "FitResult",
]

# Resolve public names on first attribute access (the training half is torch-only)
# (the pattern of gymnasium/wrappers/__init__.py) so `import gym_drex` stays light.
_LAZY = {
    "Demonstrations": "gym_drex.demos",
    "RewardModel": "gym_drex.reward_model",
    "LearnedRewardWrapper": "gym_drex.wrappers",
    "LearnedRewardVectorWrapper": "gym_drex.wrappers",
    "FitConfig": "gym_drex.fit.config",
    "FitResult": "gym_drex.fit.pipeline",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        if name == "FitResult":
            fit.require_torch()

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'gym_drex' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


register_models()
