"""The training half of gym-drex: D-REX reward learning (needs torch).

Stages, one module each: :mod:`~gym_drex.training.bc` (behaviour cloning),
:mod:`~gym_drex.training.noise` and :mod:`~gym_drex.training.rollouts` (noise
injection), :mod:`~gym_drex.training.preferences` (automatic ranking and the loss),
:mod:`~gym_drex.training.reward_net` (reward learning), :mod:`~gym_drex.training.export`
(ONNX), :mod:`~gym_drex.training.report`; :mod:`~gym_drex.training.pipeline` runs them.

This folder is ``training/``, not ``fit/``, so that ``gym_drex.fit`` can stay a plain
function: a subpackage named ``fit`` would replace the ``gym_drex.fit``
attribute with itself the moment it is imported.

Importing this package (and :mod:`~gym_drex.training.config`) loads no torch, so
``gym-drex fit --help`` stays fast.
"""

from gym_drex.training._mujoco import MujocoWarning

__all__ = ["MujocoWarning", "require_torch"]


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
