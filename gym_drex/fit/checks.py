"""What a fit accepts before any work, and what it warns about after.

Refused before any work (each error names what was expected and what was found):

* demos too small to learn from: fewer than :data:`MIN_TRANSITIONS` (100)
  transitions. The reason is behaviour cloning, the only stage that reads the demos:
  it holds out 10% of the transitions (``Method.bc_val_fraction``) to decide when to
  stop and to report its validation loss, and below 100 transitions that is fewer than
  10 held-out transitions, on which the stop and the loss are noise. One episode is
  enough (D-REX itself fits from one demonstration); snippets are cut from the noisy
  rollouts, not from the demos, so the demos' episode lengths set no minimum. The
  smallest bundled demos (Walker2d) hold 934 transitions.
* an output folder that ``force`` must not replace, an env the fit cannot make or act
  in, and choices the env's action space does not support.

Warned about after the fit (on the terminal and in report.json's ``warnings``): a
reward likely to be useless for PPO, because it pays at least as much for holding the
env's reset pose still as for the demonstrations' states (report.json's ``idle``
ratio >= 1, :data:`IDLE_WARNING_RATIO`; random-action demos give this). Such a reward
gives PPO doing nothing as an optimum. The fit still writes the model: the ratio is a
warning sign, not a proof.

Warnings of the fit itself are :class:`FitWarning`; :func:`gym_drex.fit` collects
every warning raised during its stages and shows them after its progress bars close.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym

from gym_drex._format import CARD_FILENAME
from gym_drex.demos import Demonstrations
from gym_drex.fit.config import FitConfig

__all__ = ["FitWarning", "MIN_TRANSITIONS", "IDLE_WARNING_RATIO", "check_demos_size",
           "check_out_dir", "probe_env", "idle_warning"]  # fmt: skip

#: The fewest demo transitions a fit accepts (see the module docstring).
MIN_TRANSITIONS = 100
#: The idle ratio (reset pose held / demos, per step) at which a fit warns.
IDLE_WARNING_RATIO = 1.0


class FitWarning(UserWarning):
    """A warning of the fit itself (recorded in report.json's ``warnings``).

    Example:
        >>> issubclass(FitWarning, UserWarning)
        True
    """


def check_demos_size(demos: Demonstrations, source: str = "<memory>") -> None:
    """Refuse demos with fewer than :data:`MIN_TRANSITIONS` transitions.

    Example:
        >>> import numpy as np
        >>> d = Demonstrations(obs=np.zeros((22, 3), np.float32), acts=np.zeros((20, 1)),
        ...                    lengths=np.array([10, 10]), env_id="Pendulum-v1")
        >>> check_demos_size(d, "demos.npz")
        Traceback (most recent call last):
        ...
        ValueError: demos.npz holds 20 transitions (2 episodes); a fit needs at least 100: ...
    """
    n = int(demos.n_steps)
    if n < MIN_TRANSITIONS:
        raise ValueError(
            f"{source} holds {n} transitions ({demos.n_episodes} episodes); a fit needs at "
            f"least {MIN_TRANSITIONS}: behaviour cloning holds out a tenth of them to "
            f"decide when to stop. Record more demonstrations"
        )


def check_out_dir(out: Path, force: bool, demos_path: Any) -> None:
    """Refuse, before any work, an ``out_dir`` that ``force`` must not replace.

    The folder is replaced whole (it appears complete or not at all), so it must be a
    new folder or an earlier model folder, and must not hold the demos being fit.

    Example:
        >>> import tempfile
        >>> check_out_dir(Path(tempfile.mkdtemp()), False, None)
        Traceback (most recent call last):
        ...
        FileExistsError: `out_dir` '...' already exists; pass force=True to replace it
    """
    if not out.exists():
        return
    if not force:
        raise FileExistsError(f"`out_dir` {str(out)!r} already exists; pass force=True to "
                              f"replace it")  # fmt: skip
    where = out.resolve()
    if where == Path.cwd().resolve() or where in Path.cwd().resolve().parents:
        raise ValueError(
            f"`out_dir` should be a model folder to write. Received {str(out)!r}, the working "
            f"folder or one above it, which force=True would replace whole"
        )
    if demos_path is not None:
        demos_file = Path(demos_path).expanduser().resolve()
        if demos_file == where or where in demos_file.parents:
            raise ValueError(
                f"`out_dir` {str(out)!r} holds the demos being fit ({str(demos_path)!r}), "
                f"and force=True replaces the folder whole; write the model elsewhere"
            )
    if not out.is_dir() or (
        not (out / CARD_FILENAME).is_file() and next(out.iterdir(), None) is not None
    ):
        raise FileExistsError(
            f"`out_dir` {str(out)!r} should be a new folder or a model folder (with "
            f"{CARD_FILENAME}) for force=True to replace; it is "
            f"{'a folder of other files' if out.is_dir() else 'a file'}"
        )


def probe_env(
    env_id: str, env_kwargs: dict[str, Any], demos: Demonstrations, config: FitConfig,
    source: str,
) -> tuple[gym.Space, gym.Space]:  # fmt: skip
    """Make ``env_id`` once and check that a fit can run in it with ``demos`` and
    ``config``; returns its observation and action spaces.

    Example:
        >>> from gym_drex.demos import Demonstrations
        >>> import numpy as np
        >>> d = Demonstrations(obs=np.zeros((3, 3), np.float32), acts=np.zeros((2, 1),
        ...                    np.float32), lengths=np.array([2]), env_id="Pendulum-v1")
        >>> probe_env("Pendulum-v1", {}, d, FitConfig(), "<memory>")[1]
        Box(-2.0, 2.0, (1,), float32)
    """
    try:
        probe = gym.make(env_id, **env_kwargs)
    except TypeError as e:  # a kwarg the env does not take
        raise ValueError(
            f"`env_kwargs` {env_kwargs} should be keyword arguments {env_id} takes: {e}"
        ) from None
    try:
        obs_space, act_space = probe.observation_space, probe.action_space
        if not isinstance(act_space, (gym.spaces.Box, gym.spaces.Discrete)):
            raise ValueError(
                f"{env_id} should have a Box or Discrete action space for the fit (behaviour "
                f"cloning and the noise act on these). Received {act_space}"
            )
        demos.validate(probe, min_length=1, source=source)
    finally:
        probe.close()
    box = isinstance(act_space, gym.spaces.Box)
    if config.still_pose and config.use_action and not box:
        raise ValueError(
            "`still_pose` with `use_action` needs a Box action space (zero actions mean "
            f"holding still); {env_id} has {type(act_space).__name__} actions"
        )
    if config.noise not in (None, "epsilon") and not box:
        raise ValueError(
            f"`noise` {config.noise!r} needs a Box action space; {env_id} has "
            f"{type(act_space).__name__} actions, so use noise='epsilon'"
        )
    return obs_space, act_space


def idle_warning(
    idle: dict[str, Any] | None, still_pose: bool = False, terminating: bool = True
) -> str | None:
    """The warning for a reward that pays as much for doing nothing as for the demos
    (report.json's ``idle`` ratio at least :data:`IDLE_WARNING_RATIO`), else None;
    ``still_pose``: whether the fit already ranked the still pose (then the advice
    leaves it out).

    Example:
        >>> idle_warning({"ratio": 0.2}) is None, idle_warning(None) is None
        (True, True)
        >>> print(idle_warning({"ratio": 1.3}))
        the learned reward pays 1.30x as much for holding the reset pose still as for ...
        >>> "still_pose" in idle_warning({"ratio": 1.3}, terminating=False)
        False
    """
    ratio = None if idle is None else idle.get("ratio")
    if ratio is None or not ratio >= IDLE_WARNING_RATIO:
        return None
    # the prior is measured to help only where an episode can end on falling (Hopper)
    prior = "" if still_pose or not terminating else (
        ", or with `still_pose=True`, which ranks holding still below the demonstrator")
    return (
        f"the learned reward pays {ratio:.2f}x as much for holding the reset pose still as "
        f"for the demonstrations' states (report.json `idle`), so PPO on it will likely "
        f"learn to do nothing. Check that the demos show the task (random-action demos "
        f"give this) and record more or better ones, or refit with another `seed`{prior}"
    )


def demos_source(demos: Demonstrations | str | os.PathLike) -> str:
    """How errors name the demos: the path given, or ``<memory>``.

    Example:
        >>> demos_source("d.npz")
        'd.npz'
    """
    return "<memory>" if isinstance(demos, Demonstrations) else str(demos)
