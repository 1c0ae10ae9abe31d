"""MuJoCo's C-level warnings as Python warnings, while a fit or a PPO run is going.

MuJoCo prints its warnings straight to stderr, once per model load. With mujoco 4,
every HalfCheetah env that Gymnasium builds prints a deprecation notice (its XML uses
``settotalmass``), and a fit builds 140 of them, which buries the fit's own summary.
Routed through :mod:`warnings`, each distinct message shows once, and it can be
filtered like any other: ``warnings.filterwarnings("ignore",
category=gym_drex.fit.MujocoWarning)``.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Iterator

__all__ = ["MujocoWarning", "mujoco_warnings_once"]


class MujocoWarning(UserWarning):
    """A warning MuJoCo raised in its C code (model compilation, simulation).

    Example:
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as seen:
        ...     warnings.simplefilter("always")
        ...     warnings.filterwarnings("ignore", category=MujocoWarning)  # silences them
        ...     warnings.warn("MuJoCo: settotalmass is deprecated", MujocoWarning)
        >>> seen, issubclass(MujocoWarning, UserWarning)
        ([], True)
    """


def _forward(message: str) -> None:
    try:
        warnings.warn(f"MuJoCo: {message}", MujocoWarning, stacklevel=2)
    except Exception:  # warnings turned into errors: an exception must not cross into C
        print(f"MuJoCo warning: {message}", file=sys.stderr)


@contextlib.contextmanager
def mujoco_warnings_once() -> Iterator[None]:
    """Route MuJoCo's warnings to :mod:`warnings` inside the block, then restore.

    A warning handler that someone else installed is left in place.

    Example:
        >>> import gymnasium as gym
        >>> with warnings.catch_warnings(record=True) as seen:
        ...     warnings.simplefilter("always")
        ...     with mujoco_warnings_once():
        ...         gym.make("HalfCheetah-v5").close()
        >>> all(issubclass(w.category, MujocoWarning) for w in seen)
        True
    """
    try:
        import mujoco
    except ImportError:  # pragma: no cover - gymnasium[mujoco] is a dependency
        yield
        return
    if mujoco.get_mju_user_warning() is not None:
        yield
        return
    mujoco.set_mju_user_warning(_forward)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(None)
