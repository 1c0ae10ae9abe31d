"""The training half of gym-drex: D-REX reward learning (needs torch).

Stages, one module each: :mod:`~gym_drex.training.bc` (behaviour cloning),
:mod:`~gym_drex.training.noise` and :mod:`~gym_drex.training.rollouts` (noise
injection), :mod:`~gym_drex.training.preferences` (automatic ranking and the loss),
:mod:`~gym_drex.training.reward_net` (reward learning), :mod:`~gym_drex.training.export`
(ONNX), :mod:`~gym_drex.training.report`; :mod:`~gym_drex.training.pipeline` runs them.

DESIGN.md calls this folder ``fit/``; it is ``training/`` so that ``gym_drex.fit`` can
stay a plain function: a subpackage named ``fit`` would replace the ``gym_drex.fit``
attribute with itself the moment it is imported.
"""

try:
    import torch  # noqa: F401
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "gym-drex's training half needs torch and stable-baselines3: pip install 'gym-drex[train]'"
    ) from e
