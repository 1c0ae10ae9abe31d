"""What a model's base env needs: the module its id names, the extra that installs it, its
time limit.

A base env id may name the module that registers it, Gymnasium's ``"module:EnvId"``
form (``"gymnasium_robotics:PointMaze_UMazeDense-v3"``); ``gym.make`` imports that
module first. Where the module is one that an extra of gym-drex installs,
:data:`ENV_EXTRAS` says which: this is the one place that is stated. ``gym-drex models
list`` shows what a model needs, and making its id without the module raises an
error that names the extra instead of a bare ``ModuleNotFoundError``. An id without a
module part needs nothing beyond what registers it (Gymnasium's own envs, MuJoCo
included, come with the base install).
"""

from __future__ import annotations

import importlib
import importlib.util

import gymnasium as gym

__all__ = ["ENV_EXTRAS", "env_module", "missing_module", "needs", "require_env_module"]

#: The extra of gym-drex that installs each env module a base env id may name, by the
#: module's top-level package.
ENV_EXTRAS = {"gymnasium_robotics": "robotics"}


def env_module(env_id: str) -> str | None:
    """The module a ``"module:EnvId"`` id names, or None for a plain id.

    Example:
        >>> env_module("gymnasium_robotics:PointMaze_UMazeDense-v3")
        'gymnasium_robotics'
        >>> env_module("Hopper-v5") is None
        True
    """
    module, _, _ = env_id.rpartition(":")
    return module or None


def missing_module(env_id: str) -> str | None:
    """The top-level package of ``env_id``'s module when it is not installed, else None.

    Nothing is imported: this asks the import system whether the package is there.

    Example:
        >>> missing_module("no_such_package_here.envs:Thing-v0")
        'no_such_package_here'
        >>> missing_module("gymnasium:CartPole-v1") is None
        True
    """
    module = env_module(env_id)
    if module is None:
        return None
    top = module.split(".")[0]
    try:
        found = importlib.util.find_spec(top) is not None
    except (ImportError, ValueError):  # a broken package: gym.make will say why
        found = True
    return None if found else top


def needs(env_id: str) -> str | None:
    """What to install before ``env_id`` can be made, in words; None when nothing.

    Example:
        >>> needs("no_such_package_here:Thing-v0")
        "the module 'no_such_package_here', which is not installed"
        >>> needs("Hopper-v5") is None
        True
    """
    top = missing_module(env_id)
    if top is None:
        return None
    extra = ENV_EXTRAS.get(top)
    if extra is not None:
        return f"the {extra} extra (pip install 'gym-drex[{extra}]')"
    return f"the module {top!r}, which is not installed"


def require_env_module(env_id: str, what: str = "`env_id`") -> None:
    """Raise, naming the extra to install, unless ``env_id``'s module can be imported.

    Args:
        env_id: the base env id.
        what: how the id is named in the message.

    Example:
        >>> require_env_module("Hopper-v5")  # nothing to import: no error
        >>> require_env_module("no_such_package_here:Thing-v0")
        Traceback (most recent call last):
        ...
        ModuleNotFoundError: `env_id` 'no_such_package_here:Thing-v0' needs the module ...

    Raises:
        ModuleNotFoundError: if the module's package is not installed.
    """
    top = missing_module(env_id)
    if top is None:
        return
    extra = ENV_EXTRAS.get(top)
    how = (
        f"install the {extra} extra: pip install 'gym-drex[{extra}]'"
        if extra is not None
        else f"install the package that provides {top!r}"
    )
    raise ModuleNotFoundError(
        f"{what} {env_id!r} needs the module {top!r}, which is not installed; {how}",
        name=top,
    )


def base_max_episode_steps(env_id: str, *, load: bool = False) -> int | None:
    """The base env's registered time limit (``module:EnvId`` ids too), or None.

    With ``load`` false, no module is imported: a ``module:EnvId`` whose module is not
    imported yet gives None. With ``load``, the module is imported first; one that
    cannot be imported gives None too (``gym.make`` then says why).

    Example:
        >>> base_max_episode_steps("Hopper-v5")
        1000
        >>> base_max_episode_steps("no_such_package_here:Thing-v0", load=True) is None
        True
    """
    module, _, name = env_id.rpartition(":")
    if module and load:
        try:
            importlib.import_module(module)
        except ImportError:
            return None
    spec = gym.registry.get(name)
    return None if spec is None else spec.max_episode_steps
