"""A grid file (``benchmarks/grids/*.toml``): envs x variants x noise types x seeds.

:func:`load_grid` reads and checks one; the :class:`Grid` it returns lists its
:class:`Cell` s in run order and says what each cell's result depends on: its fit
config as the fit records it (:meth:`Grid.fit_config`) and a fingerprint of the rest
(:meth:`Grid.fingerprint`). The grid's keys follow ``gym-drex train``'s surface:
``ppo`` and ``ppo_tries``; the ``[fit]`` table takes the fields of
:class:`~gym_drex.fit.config.FitConfig`.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

__all__ = ["Grid", "Cell", "load_grid", "VARIANTS", "PRESET_NOISE", "PPO_SETTINGS"]

VARIANTS = ("improved", "drex", "oracle")
#: Grid noise entry meaning "each variant's own default noise type".
PRESET_NOISE = "preset"
#: A grid's ``ppo`` key: the RL Zoo's tuned settings for the env (the default, Table 2's
#: protocol) or SB3's defaults plus VecNormalize (see :mod:`gym_drex.bench.ppo_settings`).
PPO_SETTINGS = ("zoo", "sb3")
#: The keys of a grid file.
KEYS = ("name", "envs", "variants", "noise", "seeds", "timesteps", "demos", "eval_episodes",
        "fit", "ppo", "ppo_tries")  # fmt: skip


@functools.cache
def _watches_termination(env_id: str, fixed_horizon: bool) -> bool:
    """:func:`~gym_drex.fit.rollouts.watches_termination`, False for an env that
    cannot be resolved (:func:`load_grid` reports unknown envs)."""
    from gym_drex.fit.rollouts import watches_termination

    try:
        return watches_termination(env_id, fixed_horizon)
    except Exception:  # noqa: BLE001 - an unknown env is load_grid's error to raise
        return False


@functools.cache
def _box_actions(env_id: str) -> bool:
    """Whether ``env_id``'s action space is a Box (True if the env cannot be made:
    :func:`load_grid` reports unknown envs)."""
    import gymnasium as gym

    try:
        env = gym.make(env_id)  # a module:EnvId id imports its module
    except Exception:  # noqa: BLE001 - an unknown env is load_grid's error to raise
        return True
    try:
        return isinstance(env.action_space, gym.spaces.Box)
    finally:
        env.close()


@dataclass(frozen=True)
class Cell:
    """One grid cell; ``key`` identifies it in the results file.

    Example:
        >>> c = Cell("Hopper-v5", "improved", "ou", 25)
        >>> c.variant, c.key
        ('improved', 'Hopper-v5/improved/ou/seed25')
    """

    env_id: str
    variant: str
    noise: str | None
    seed: int

    @property
    def key(self) -> str:
        """``env/variant/noise/seedN``, the cell's id in the results file.

        Example:
            >>> Cell("Hopper-v5", "oracle", None, 3).key
            'Hopper-v5/oracle/-/seed3'
        """
        return f"{self.env_id}/{self.variant}/{self.noise or '-'}/seed{self.seed}"


@dataclass(frozen=True)
class Grid:
    """A parsed grid file.

    ``ppo_kwargs`` (Python only, not a grid-file key) overrides single PPO arguments of
    every cell, for quick runs and tests (see ``train_policy``).

    Example:
        >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["improved", "oracle"],
        ...          noise=["epsilon", "ou"], seeds=[0], timesteps=256,
        ...          demos={"Pendulum-v1": "d.npz"})
        >>> for c in g.cells():
        ...     print(c.key)
        Pendulum-v1/improved/epsilon/seed0
        Pendulum-v1/improved/ou/seed0
        Pendulum-v1/oracle/-/seed0
    """

    name: str
    envs: list[str]
    variants: list[str]
    noise: list[str]
    seeds: list[int]
    timesteps: int
    demos: dict[str, str]
    eval_episodes: int = 10
    fit: dict[str, Any] = field(default_factory=dict)
    root: str = "."
    ppo: str = "zoo"
    ppo_tries: int = 1
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)

    def cells(self) -> list[Cell]:
        """Cells in run order: seed-major, so a stopped grid has every variant's
        first seeds rather than all seeds of one variant.

        The noise entry ``"preset"`` stands for each variant's own default noise type
        (Ornstein-Uhlenbeck for ``improved``, epsilon-greedy for ``drex``); the cell
        keys name the resolved type, so a cell is the same whichever way it was asked.

        Example:
            >>> g = Grid(name="t", envs=["E-v0"], variants=["improved", "drex"],
            ...          noise=["preset", "ou"], seeds=[0], timesteps=1, demos={})
            >>> [c.key for c in g.cells()]
            ['E-v0/improved/ou/seed0', 'E-v0/drex/epsilon/seed0', 'E-v0/drex/ou/seed0']
        """
        out = []
        for seed in self.seeds:
            for env in self.envs:
                for variant in self.variants:
                    noises = [None] if variant == "oracle" else self.noises(variant, env)
                    out.extend(Cell(env, variant, n, seed) for n in noises)
        return out

    def noises(self, variant: str, env_id: str | None = None) -> list[str]:
        """The grid's noise types for ``variant``, with ``"preset"`` resolved and
        duplicates dropped (see :meth:`cells`). With ``env_id``, ``"preset"`` on an env
        with discrete actions resolves to epsilon-greedy, as the fit itself does.

        Example:
            >>> g = Grid(name="t", envs=[], variants=[], noise=["preset", "epsilon"],
            ...          seeds=[], timesteps=1, demos={})
            >>> g.noises("drex"), g.noises("improved"), g.noises("improved", "CartPole-v1")
            (['epsilon'], ['ou', 'epsilon'], ['epsilon'])
        """
        from gym_drex.fit.config import METHODS, noise_for_actions

        out: list[str] = []
        for n in self.noise:
            if n == PRESET_NOISE:
                n = METHODS[variant].noise
                if env_id is not None:
                    n = noise_for_actions(n, _box_actions(env_id))
            if n not in out:
                out.append(n)
        return out

    def fingerprint(self, cell: Cell) -> str:
        """A short hash of what a cell's result depends on besides its key, budget and
        fit config: the evaluation episodes, the PPO settings and tries, the Python-only
        ``ppo_kwargs`` (when not empty) and the demos file's contents.

        Example:
            >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
            ...          seeds=[0], timesteps=256, demos={})
            >>> len(g.fingerprint(g.cells()[0]))
            16
        """
        import hashlib

        parts: dict[str, Any] = {"eval_episodes": self.eval_episodes, "ppo": self.ppo,
                                 "ppo_tries": self.ppo_tries}  # fmt: skip
        if self.ppo_kwargs:
            parts["ppo_kwargs"] = self.ppo_kwargs
        if cell.variant != "oracle":
            from gym_drex.store import sha256_file

            parts["demos_sha256"] = sha256_file(self.demos_path(cell.env_id))
        blob = json.dumps(parts, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def config(self, cell: Cell) -> Any:
        """The cell's :class:`~gym_drex.fit.config.FitConfig` (None for the oracle):
        its variant's preset, the ``[fit]`` table, the cell's seed and noise type.

        Example:
            >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["drex"], noise=["ou"],
            ...          seeds=[3], timesteps=256, demos={}, fit={"n_pairs": 10})
            >>> c = g.config(g.cells()[0])
            >>> c.preset, c.seed, c.noise, c.n_pairs
            ('drex', 3, 'ou', 10)
        """
        if cell.variant == "oracle":
            return None
        from gym_drex.fit.config import FitConfig

        return FitConfig(**{**self.fit, "preset": cell.variant, "seed": cell.seed,
                            "noise": cell.noise})  # fmt: skip

    def fit_config(self, cell: Cell) -> dict[str, Any] | None:
        """The cell's config (:meth:`config`) as the fit resolves and records it: a
        dict with the offset rule the env gets (None for the oracle).

        A results line whose recorded config differs from this one was fitted
        otherwise and does not count as done (see
        :func:`~gym_drex.bench.results.config_matches`).

        Example:
            >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["improved"],
            ...          noise=["ou"], seeds=[3], timesteps=256, demos={})
            >>> c = g.fit_config(g.cells()[0])
            >>> c["seed"], c["noise"], c["offset"]  # Pendulum never terminates
            (3, 'ou', 'floor')
        """
        cfg = self.config(cell)
        if cfg is None:
            return None
        from gym_drex.fit.config import offset_for_env

        method = cfg.method
        watches = _watches_termination(cell.env_id, method.fixed_horizon)
        offset = offset_for_env(cfg.offset or method.offset, watches)
        return {**cfg.to_dict(), "offset": offset}

    def demos_path(self, env_id: str) -> Path:
        """The demos file of ``env_id``, relative paths taken from the grid file's folder.

        Example:
            >>> Grid(name="t", envs=[], variants=[], noise=[], seeds=[], timesteps=1,
            ...      demos={"E-v0": "/d/e.npz"}).demos_path("E-v0").as_posix()
            '/d/e.npz'
        """
        if env_id not in self.demos:
            raise ValueError(f"`demos` in the grid file has no entry for {env_id!r}")
        p = Path(self.demos[env_id])
        return p if p.is_absolute() else Path(self.root) / p


def load_grid(path: str | os.PathLike, *, check_envs: bool = True) -> Grid:
    """Read a grid TOML file (see ``benchmarks/grids/``).

    Keys: ``name``, ``envs``, ``variants``, ``seeds`` and ``timesteps`` (required);
    ``noise`` (default ``["preset"]``), ``eval_episodes`` (10), ``ppo`` (``"zoo"``: the
    RL Zoo's settings for the env; ``"sb3"``: SB3's defaults plus VecNormalize),
    ``ppo_tries`` (1; K: K PPO runs a cell, the one whose kept policy rescores best on
    the learned reward kept, as ``gym-drex train --ppo-tries K`` does), a ``[demos]``
    table (env id -> demos file, relative to the grid file) and a ``[fit]`` table of
    :class:`~gym_drex.fit.config.FitConfig` fields applied to every fitted cell.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "g.toml"
        >>> _ = p.write_text('name="t"\\nenvs=["Pendulum-v1"]\\nvariants=["oracle"]\\n'
        ...                  'seeds=[0, 1]\\ntimesteps=128\\n')
        >>> len(load_grid(p).cells())
        2

    Args:
        path: the grid file.
        check_envs: make every env and read every demos file (does it exist, do its
            spaces fit the env, can the noise types act on its actions). A report
            (``gym-drex bench --report``) passes False: it renders results on a
            machine that may lack the demos.

    Raises:
        ValueError: for a missing or unknown key (the closest known one suggested), a
            value of the wrong type, a repeated env, variant, noise type or seed, an
            unknown variant or noise type, a ``[fit]`` field that FitConfig rejects,
            an env that cannot be made, a noise type its actions cannot take, or an env
            that needs demos (a non-oracle variant) without a ``[demos]`` file that
            exists and fits it. Everything is checked here, so a mistake fails at once
            rather than hours into the grid.
        FileNotFoundError: if the grid file does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"grid file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name} is not valid TOML: {e}") from e
    keys = _Keys(data, path.name)
    grid = Grid(
        name=keys.name(path.stem), envs=keys.str_list("envs"), variants=keys.variants(),
        noise=keys.noise(), seeds=keys.seeds(), timesteps=keys.positive_int("timesteps"),
        demos={str(k): str(v) for k, v in keys.table("demos").items()},
        eval_episodes=keys.positive_int("eval_episodes", 10), fit=keys.fit(),
        root=str(path.parent.resolve()), ppo=keys.ppo(),
        ppo_tries=keys.positive_int("ppo_tries", 1),
    )  # fmt: skip
    _check_fit(grid, path.name)
    if check_envs:
        for env in grid.envs:
            _check_env(grid, env, path.name)
    return grid


class _Keys:
    """The values of a grid file's keys, each checked, with errors naming the file."""

    def __init__(self, data: dict[str, Any], where: str) -> None:
        self.data, self.where = data, where
        unknown = sorted(set(data) - set(KEYS))
        if unknown:
            near = difflib.get_close_matches(unknown[0], sorted(KEYS), n=1)
            hint = f" (did you mean `{near[0]}`?)" if near else ""
            raise ValueError(f"unknown key(s) {unknown} in {where}{hint}; known: "
                             f"{sorted(KEYS)}")  # fmt: skip
        for key in ("envs", "variants", "seeds", "timesteps"):
            if key not in data:
                raise ValueError(f"`{key}` is missing from {where}")

    def name(self, default: str) -> str:
        value = self.data.get("name", default)
        if not isinstance(value, str) or not value:
            raise ValueError(f"`name` in {self.where} should be a non-empty string. "
                             f"Received {value!r}")  # fmt: skip
        return value

    def no_repeats(self, key: str, value: list) -> None:
        repeated = sorted({v for v in value if value.count(v) > 1}, key=str)
        if repeated:
            raise ValueError(f"`{key}` in {self.where} should not repeat a value (each would "
                             f"run the same cells again). Received {value!r}, repeating "
                             f"{repeated}")  # fmt: skip

    def str_list(self, key: str, default: list[str] | None = None) -> list[str]:
        value = self.data.get(key, default)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise ValueError(f"`{key}` in {self.where} should be a non-empty list of strings. "
                             f"Received {value!r}")  # fmt: skip
        self.no_repeats(key, value)
        return list(value)

    def positive_int(self, key: str, default: int | None = None) -> int:
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"`{key}` in {self.where} should be a positive integer. "
                             f"Received {value!r}")  # fmt: skip
        return value

    def table(self, key: str) -> dict[str, Any]:
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            raise ValueError(f"`{key}` in {self.where} should be a table ([{key}])")
        return dict(value)

    def variants(self) -> list[str]:
        variants = self.str_list("variants")
        bad = [v for v in variants if v not in VARIANTS]
        if bad:
            raise ValueError(f"`variants` in {self.where} should be among {VARIANTS}. "
                             f"Received {bad}")  # fmt: skip
        return variants

    def noise(self) -> list[str]:
        from gym_drex.fit.config import NOISE_TYPES

        noise = self.str_list("noise", [PRESET_NOISE])
        bad = [n for n in noise if n not in (PRESET_NOISE, *NOISE_TYPES)]
        if bad:
            raise ValueError(f"`noise` in {self.where} should be among "
                             f"{(PRESET_NOISE, *NOISE_TYPES)}. Received {bad}")  # fmt: skip
        return noise

    def seeds(self) -> list[int]:
        seeds = self.data["seeds"]
        ints = isinstance(seeds, list) and all(
            isinstance(s, int) and not isinstance(s, bool) for s in seeds)  # fmt: skip
        if not seeds or not ints:
            raise ValueError(f"`seeds` in {self.where} should be a non-empty list of "
                             f"integers. Received {seeds!r}")  # fmt: skip
        self.no_repeats("seeds", seeds)
        return list(seeds)

    def ppo(self) -> str:
        ppo = self.data.get("ppo", "zoo")
        if ppo not in PPO_SETTINGS:
            raise ValueError(f"`ppo` in {self.where} should be one of {PPO_SETTINGS}. "
                             f"Received {ppo!r}")  # fmt: skip
        return ppo

    def fit(self) -> dict[str, Any]:
        from gym_drex.fit.config import FitConfig

        fit = self.table("fit")
        fields = {f.name for f in dataclasses.fields(FitConfig)}
        for key in fit:  # checked for oracle-only grids too: it is part of the grid
            if key not in fields:
                near = difflib.get_close_matches(key, sorted(fields), n=1)
                hint = f" (did you mean `{near[0]}`?)" if near else ""
                raise ValueError(f"[fit] in {self.where}: unknown FitConfig field `{key}`"
                                 f"{hint}; known: {sorted(fields)}")  # fmt: skip
        for key, source in (("seed", "seeds"), ("noise", "noise"), ("preset", "variants")):
            if key in fit:
                raise ValueError(f"`{key}` cannot be set in [fit] of {self.where}: each cell "
                                 f"takes it from the grid's `{source}` list")  # fmt: skip
        return fit


def _check_fit(grid: Grid, where: str) -> None:
    """Every fitted variant and noise type makes a valid FitConfig with ``[fit]``."""
    from gym_drex.fit.config import FitConfig

    for variant in (v for v in grid.variants if v != "oracle"):
        for n in grid.noises(variant):
            try:
                FitConfig(**{**grid.fit, "preset": variant, "noise": n})
            except TypeError as e:
                raise ValueError(f"[fit] in {where}: {e}") from e
            except ValueError as e:
                raise ValueError(f"{where} ({variant}, noise {n!r}): {e}") from e


def _check_env(grid: Grid, env: str, where: str) -> None:
    """``env`` can be made, its actions take the grid's noise types, and a fitted
    variant has demos for it that exist and fit it."""
    import gymnasium as gym

    try:
        made = gym.make(env)  # a module:EnvId id imports its module
    except Exception as e:  # noqa: BLE001 - any failure to make it is the grid's error
        raise ValueError(f"`envs` in {where}: {env!r} cannot be made: {e}") from None
    made.close()
    fitted = [v for v in grid.variants if v != "oracle"]
    explicit = {n for n in grid.noise if n != PRESET_NOISE} - {"epsilon"}
    if fitted and explicit and not isinstance(made.action_space, gym.spaces.Box):
        raise ValueError(
            f"`noise` in {where}: {sorted(explicit)} need a Box action space, and {env} has "
            f"{type(made.action_space).__name__} actions (use 'epsilon' or 'preset')"
        )
    if not fitted:
        return
    if env not in grid.demos:
        raise ValueError(f"[demos] in {where} has no entry for {env!r} (the "
                         f"{', '.join(fitted)} variant(s) fit from demos)")  # fmt: skip
    demos = grid.demos_path(env)
    if not demos.is_file():
        raise ValueError(f"the demos for {env} in {where} do not exist: {demos}")
    from gym_drex.demos import Demonstrations, DemonstrationsError

    try:
        Demonstrations.load(demos, env=made)
    except DemonstrationsError as e:
        raise ValueError(f"[demos] {env!r} in {where} ({demos}) does not fit the env: "
                         f"{e}") from None  # fmt: skip
