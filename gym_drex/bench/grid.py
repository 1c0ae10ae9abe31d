"""``gym-drex bench``: a grid of envs x reward variants x noise types x seeds.

Each cell fits a reward (``improved`` or ``drex`` preset; none for ``oracle``), trains
PPO on it (:func:`gym_drex.bench.train.train_policy`) and evaluates on the true
reward. A finished cell appends one JSON line to the results file, written by the
parent process only, flushed and fsynced; a rerun skips cells already there, so a
grid stopped at any moment continues where it left off.

Executors: ``local`` (a process pool, one torch thread per worker) and ``ray``
(the same cell function as Ray tasks, so the grid scales to a cluster unchanged).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import platform
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "Grid", "Cell", "load_grid", "done_cells", "config_matches", "knobs_match", "run_cell",
    "run_grid", "read_results", "append_line",
]

VARIANTS = ("improved", "drex", "oracle")
#: Grid noise entry meaning "each variant's own default noise type".
PRESET_NOISE = "preset"
#: A grid's ``ppo`` key: the RL Zoo's tuned settings for the env (the default, Table 2's
#: protocol) or SB3's defaults plus VecNormalize
#: (see :func:`~gym_drex.bench.train.ppo_hyperparams`).
PPO_SETTINGS = ("zoo", "sb3")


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
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)
    select_every: int | None = None
    select_episodes: int = 5
    rescore_episodes: int = 0
    ppo_seed_offset: int = 0
    ppo_tries: int = 1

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
        from gym_drex.fit.config import FitConfig, noise_for_actions

        out: list[str] = []
        for n in self.noise:
            if n == PRESET_NOISE:
                n = FitConfig.preset(variant).noise
                if env_id is not None:
                    n = noise_for_actions(n, _box_actions(env_id))
            if n not in out:
                out.append(n)
        return out

    def fingerprint(self, cell: Cell) -> str:
        """A short hash of what a cell's result depends on besides its key and budget:
        the ``[fit]`` table, the evaluation episodes, the PPO settings (when not the
        zoo's), the ``[ppo_kwargs]`` table (when not empty), the policy selection (when
        on) and its rescoring (when on), the PPO seed offset (when not 0), the PPO
        tries (when more than 1) and the demos file's contents.

        Example:
            >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
            ...          seeds=[0], timesteps=256, demos={})
            >>> len(g.fingerprint(g.cells()[0]))
            16
        """
        import hashlib

        parts: dict[str, Any] = {"fit": self.fit, "eval_episodes": self.eval_episodes}
        if self.ppo != "zoo":  # added later: zoo lines keep the fingerprints they were run with
            parts["ppo"] = self.ppo
        if self.ppo_kwargs:  # the same: lines without overrides keep theirs
            parts["ppo_kwargs"] = self.ppo_kwargs
        if self.select_every is not None:  # the same: lines without selection keep theirs
            parts["select"] = {"every": self.select_every, "episodes": self.select_episodes}
        if self.rescore_episodes:  # the same: lines without rescoring keep theirs
            parts["rescore_episodes"] = self.rescore_episodes
        if self.ppo_seed_offset:  # the same: lines with PPO seed = fit seed keep theirs
            parts["ppo_seed_offset"] = self.ppo_seed_offset
        if self.ppo_tries > 1:  # the same: lines with one PPO run keep theirs
            parts["ppo_tries"] = self.ppo_tries
        if cell.variant != "oracle":
            from gym_drex.store import sha256_file

            parts["demos_sha256"] = sha256_file(self.demos_path(cell.env_id))
        blob = json.dumps(parts, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def ppo_seed(self, cell: Cell) -> int:
        """The seed of a cell's PPO run and evaluation: the cell's seed, plus
        ``ppo_seed_offset`` (0 unless the grid sets it), so that a grid can train PPO
        again, with other seeds, on the same fits as another grid.

        Example:
            >>> g = Grid(name="t", envs=["E-v0"], variants=["improved"], noise=["ou"],
            ...          seeds=[15], timesteps=1, demos={}, ppo_seed_offset=100)
            >>> g.ppo_seed(g.cells()[0])
            115
        """
        return cell.seed + self.ppo_seed_offset

    def fit_config(self, cell: Cell) -> dict[str, Any] | None:
        """The resolved :class:`FitConfig` of a cell as a dict (None for the oracle):
        the preset's current defaults, the ``[fit]`` table, the cell's seed and noise.

        A results line whose recorded config differs from this one was fitted with other
        knobs (for example before a preset's defaults changed) and no longer counts as
        done (see :func:`done_cells`).

        Example:
            >>> g = Grid(name="t", envs=["Pendulum-v1"], variants=["drex"], noise=["ou"],
            ...          seeds=[3], timesteps=256, demos={}, fit={"n_pairs": 10})
            >>> c = g.fit_config(g.cells()[0])
            >>> c["seed"], c["noise"], c["n_pairs"], c["ensemble_size"]
            (3, 'ou', 10, 3)
        """
        if cell.variant == "oracle":
            return None
        from gym_drex.fit.config import FitConfig, offset_for_env

        cfg = FitConfig.preset(cell.variant, **{**self.fit, "seed": cell.seed, "noise": cell.noise})
        offset = offset_for_env(cfg.offset, _watches_termination(cell.env_id, cfg.fixed_horizon))
        return {**cfg.to_dict(), "offset": offset}  # as the fit resolves and records it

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


def _check_env(env: str, where: str) -> Any:
    """``env`` made once and closed (a ``module:EnvId`` id imports its module), for its
    spaces; a ValueError naming the grid file if it cannot be made."""
    import gymnasium as gym

    try:
        made = gym.make(env)
    except Exception as e:  # noqa: BLE001 - any failure to make it is the grid's error
        raise ValueError(f"`envs` in {where}: {env!r} cannot be made: {e}") from None
    made.close()
    return made


def load_grid(path: str | os.PathLike, *, check_envs: bool = True) -> Grid:
    """Read a grid TOML file (see ``benchmarks/grids/``).

    Keys: ``name``, ``envs``, ``variants``, ``seeds`` and ``timesteps`` (required);
    ``noise`` (default ``["preset"]``), ``eval_episodes`` (10), ``ppo`` (``"zoo"``: the
    RL Zoo's settings for the env; ``"sb3"``: SB3's defaults plus VecNormalize), a
    ``[demos]`` table (env id -> demos file, relative to the grid file), a ``[fit]``
    table of FitConfig knobs applied to every fitted cell, a ``[ppo_kwargs]`` table of
    PPO overrides, ``select_every`` / ``select_episodes`` (off / 5: keep the policy
    that scores best on the training reward too, see
    :func:`~gym_drex.bench.train.train_policy`), ``rescore_episodes`` (0; K: score the
    kept policy again on K other starts, which ``ppo_tries`` then compares; needs
    ``select_every``), ``ppo_seed_offset`` (0: PPO's seed
    is the cell's seed; N: seed + N, the same fits trained with other PPO seeds), and
    ``ppo_tries`` (1; K: K PPO runs a cell, one after another or ``ppo_workers`` of
    :func:`run_grid` at once, the best-scoring kept, see ``train_policy``; needs
    ``select_every``).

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
            unknown variant or noise type, a ``[fit]`` option that FitConfig rejects,
            an env that cannot be made, a noise type its actions cannot take, or an env
            that needs demos (a non-oracle variant) without a ``[demos]`` file that
            exists and fits it. Everything is checked here, so a mistake fails at once
            rather than hours into the grid.
        FileNotFoundError: if the grid file does not exist.
    """
    import difflib

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"grid file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name} is not valid TOML: {e}") from e
    known = {"name", "envs", "variants", "noise", "seeds", "timesteps", "demos",
             "eval_episodes", "fit", "ppo", "ppo_kwargs", "select_every",
             "select_episodes", "rescore_episodes", "ppo_seed_offset", "ppo_tries"}  # fmt: skip
    unknown = sorted(set(data) - known)
    if unknown:
        near = difflib.get_close_matches(unknown[0], sorted(known), n=1)
        hint = f" (did you mean `{near[0]}`?)" if near else ""
        raise ValueError(f"unknown key(s) {unknown} in {path.name}{hint}; known: "
                         f"{sorted(known)}")  # fmt: skip
    if "name" in data and (not isinstance(data["name"], str) or not data["name"]):
        raise ValueError(f"`name` in {path.name} should be a non-empty string. "
                         f"Received {data['name']!r}")  # fmt: skip
    for key in ("envs", "variants", "seeds", "timesteps"):
        if key not in data:
            raise ValueError(f"`{key}` is missing from {path.name}")

    def no_repeats(key: str, value: list) -> None:
        repeated = sorted({v for v in value if value.count(v) > 1}, key=str)
        if repeated:
            raise ValueError(f"`{key}` in {path.name} should not repeat a value (each would "
                             f"run the same cells again). Received {value!r}, repeating "
                             f"{repeated}")  # fmt: skip

    def str_list(key: str, default: list[str] | None = None) -> list[str]:
        value = data.get(key, default)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise ValueError(f"`{key}` in {path.name} should be a non-empty list of strings. "
                             f"Received {value!r}")  # fmt: skip
        no_repeats(key, value)
        return list(value)

    def nonnegative_int(key: str) -> int:
        value = data.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"`{key}` in {path.name} should be a non-negative integer. "
                             f"Received {value!r}")  # fmt: skip
        return value

    def positive_int(key: str, default: int | None = None) -> int:
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"`{key}` in {path.name} should be a positive integer. "
                             f"Received {value!r}")  # fmt: skip
        return value

    envs, variants = str_list("envs"), str_list("variants")
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise ValueError(f"`variants` in {path.name} should be among {VARIANTS}. Received {bad}")
    noise = str_list("noise", [PRESET_NOISE])
    from gym_drex.fit.config import NOISE_TYPES

    bad = [n for n in noise if n not in (PRESET_NOISE, *NOISE_TYPES)]
    if bad:
        raise ValueError(f"`noise` in {path.name} should be among "
                         f"{(PRESET_NOISE, *NOISE_TYPES)}. Received {bad}")  # fmt: skip
    seeds = data["seeds"]
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)):  # fmt: skip
        raise ValueError(f"`seeds` in {path.name} should be a non-empty list of integers. "
                         f"Received {seeds!r}")  # fmt: skip
    no_repeats("seeds", seeds)
    for key in ("demos", "fit", "ppo_kwargs"):
        if not isinstance(data.get(key, {}), dict):
            raise ValueError(f"`{key}` in {path.name} should be a table ([{key}])")
    from gym_drex.fit.config import FitConfig

    knobs = {f.name for f in dataclasses.fields(FitConfig)}
    for key in data.get("fit", {}):  # checked for oracle-only grids too: it is fingerprinted
        if key not in knobs:
            near = difflib.get_close_matches(key, sorted(knobs), n=1)
            hint = f"; did you mean `{near[0]}`?" if near else ""
            raise ValueError(f"[fit] in {path.name}: unknown FitConfig knob `{key}`{hint} "
                             f"(`gym-drex fit --help` lists them)")  # fmt: skip
    ppo = data.get("ppo", "zoo")
    if ppo not in PPO_SETTINGS:
        raise ValueError(f"`ppo` in {path.name} should be one of {PPO_SETTINGS}. "
                         f"Received {ppo!r}")  # fmt: skip
    if "select_episodes" in data and "select_every" not in data:
        raise ValueError(f"`select_episodes` in {path.name} needs `select_every` (how often "
                         f"to check); it has none")  # fmt: skip
    if "rescore_episodes" in data and "select_every" not in data:
        raise ValueError(f"`rescore_episodes` in {path.name} needs `select_every` (it "
                         f"rescores the policy selection kept); it has none")  # fmt: skip
    if "ppo_tries" in data and "select_every" not in data:
        raise ValueError(f"`ppo_tries` in {path.name} needs `select_every` (the runs are "
                         f"compared by their selection scores); it has none")  # fmt: skip
    grid = Grid(
        name=str(data.get("name", path.stem)),
        envs=envs,
        variants=variants,
        noise=noise,
        seeds=list(seeds),
        timesteps=positive_int("timesteps"),
        demos={str(k): str(v) for k, v in data.get("demos", {}).items()},
        eval_episodes=positive_int("eval_episodes", 10),
        fit=dict(data.get("fit", {})),
        root=str(path.parent.resolve()),
        ppo=ppo,
        ppo_kwargs=dict(data.get("ppo_kwargs", {})),
        select_every=positive_int("select_every") if "select_every" in data else None,
        select_episodes=positive_int("select_episodes", 5),
        rescore_episodes=nonnegative_int("rescore_episodes"),
        ppo_seed_offset=nonnegative_int("ppo_seed_offset"),
        ppo_tries=positive_int("ppo_tries", 1),
    )
    if grid.ppo_kwargs:
        from gym_drex.bench.train import check_ppo_overrides

        check_ppo_overrides(grid.ppo_kwargs, f"[ppo_kwargs] in {path.name}")
    fitted = [v for v in variants if v != "oracle"]
    if fitted:
        from gym_drex.fit.config import FitConfig

        for key, source in (("seed", "seeds"), ("noise", "noise")):
            if key in grid.fit:
                raise ValueError(f"`{key}` cannot be set in [fit] of {path.name}: each cell "
                                 f"takes it from the grid's `{source}` list")  # fmt: skip
        for variant in fitted:
            for n in grid.noises(variant):
                try:
                    FitConfig.preset(variant, **{**grid.fit, "noise": n})
                except TypeError as e:
                    raise ValueError(f"[fit] in {path.name}: {e}") from e
                except ValueError as e:
                    raise ValueError(f"{path.name} ({variant}, noise {n!r}): {e}") from e
    if not check_envs:
        return grid
    from gymnasium.spaces import Box

    for env in envs:
        made = _check_env(env, path.name)
        explicit = [n for n in noise if n != PRESET_NOISE]
        if fitted and set(explicit) - {"epsilon"} and not isinstance(made.action_space, Box):
            raise ValueError(
                f"`noise` in {path.name}: {sorted(set(explicit) - {'epsilon'})} need a Box "
                f"action space, and {env} has {type(made.action_space).__name__} actions "
                f"(use 'epsilon' or 'preset')"
            )
        if not fitted:
            continue
        if env not in grid.demos:
            raise ValueError(f"[demos] in {path.name} has no entry for {env!r} (the "
                             f"{', '.join(fitted)} variant(s) fit from demos)")  # fmt: skip
        demos = grid.demos_path(env)
        if not demos.is_file():
            raise ValueError(f"the demos for {env} in {path.name} do not exist: {demos}")
        from gym_drex.demos import Demonstrations, DemonstrationsError

        try:
            Demonstrations.load(demos, env=made)
        except DemonstrationsError as e:
            raise ValueError(f"[demos] {env!r} in {path.name} ({demos}) does not fit the env: "
                             f"{e}") from None  # fmt: skip
    return grid


def done_cells(
    results: str | os.PathLike,
    *,
    timesteps: int | None = None,
    ppo: str | None = None,
    fingerprints: dict[str, str] | None = None,
    configs: dict[str, dict[str, Any] | None] | None = None,
) -> set[str]:
    """Keys of the cells already in a results file (a torn last line is ignored).

    With ``timesteps``, only lines run with that PPO budget count, so a grid whose
    budget was changed reruns its cells instead of taking the old ones as done. With
    ``ppo``, only lines trained with those PPO settings count (a line that does not
    record them was run with the zoo's, the only settings grids had then). With
    ``fingerprints`` (cell key -> :meth:`Grid.fingerprint`), a line whose recorded
    fingerprint differs (the grid's ``[fit]`` table, evaluation or demos file changed)
    does not count either; lines written before fingerprints existed still do. With
    ``configs`` (cell key -> :meth:`Grid.fit_config`), a fitted line whose recorded fit
    config differs on any knob both have does not count: the preset changed since. A
    knob the line does not record (added later) is not compared; new knobs default to
    the old behaviour.

    Example:
        >>> import json, tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text(json.dumps({"cell": "E/oracle/-/seed0", "timesteps": 256})
        ...                  + "\\n" + '{"cell": "E/orac')
        >>> done_cells(p), done_cells(p, timesteps=1000)
        ({'E/oracle/-/seed0'}, set())
        >>> done_cells(p, ppo="zoo"), done_cells(p, ppo="sb3")
        ({'E/oracle/-/seed0'}, set())
        >>> done_cells("/nonexistent.jsonl")
        set()
    """
    path = Path(results)
    if not path.exists():
        return set()
    keys = set()
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            if timesteps is not None and row.get("timesteps") != timesteps:
                continue
            if ppo is not None and row.get("ppo", "zoo") != ppo:
                continue
            fp = row.get("fingerprint")
            if fingerprints is not None and fp is not None and fp != fingerprints.get(row["cell"]):
                continue
            if configs is not None and not config_matches(row, configs.get(row["cell"])):
                continue
            keys.add(row["cell"])
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            continue  # a line cut short by a stop; the cell simply runs again
    return keys


def config_matches(row: dict[str, Any], config: dict[str, Any] | None) -> bool:
    """Whether a results line was fitted with ``config`` (on the knobs both record).

    Oracle lines (no fit) and lines without a recorded config always match.

    Example:
        >>> row = {"fit": {"config": {"seed": 0, "gamma": 0.99}}}
        >>> config_matches(row, {"seed": 0, "gamma": 0.99, "new_knob": 1})
        True
        >>> config_matches(row, {"seed": 0, "gamma": 1.0})
        False
    """
    recorded = (row.get("fit") or {}).get("config")
    if config is None or not isinstance(recorded, dict):
        return True
    return knobs_match(recorded, config)


def knobs_match(recorded: dict[str, Any], config: dict[str, Any]) -> bool:
    """Whether a recorded FitConfig dict agrees with ``config`` on the knobs it has. A
    knob of :data:`~gym_drex.fit.config.LEGACY_KNOBS` it lacks is compared at its
    old value; any other knob added since is assumed to default to the old behaviour.

    Example:
        >>> knobs_match({"seed": 0}, {"seed": 0, "new_knob": 1})
        True
        >>> knobs_match({"seed": 1}, {"seed": 0})
        False
        >>> knobs_match({"seed": 0}, {"seed": 0, "offset": "absorbing"})
        False
    """
    from gym_drex.fit.config import with_legacy_knobs

    recorded = with_legacy_knobs(recorded)
    return all(recorded[k] == v for k, v in config.items() if k in recorded)


def run_cell(cell: Cell, grid: Grid, workdir: str, ppo_workers: int = 1) -> dict[str, Any]:
    """Fit (unless oracle), train PPO and evaluate one cell; returns its JSON line.

    ``ppo_workers`` runs that many of the cell's ``ppo_tries`` at once, one process
    each (the result is the same as one after another).

    Example:
        >>> import tempfile
        >>> g = Grid(name="doc", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
        ...          seeds=[0], timesteps=64, demos={}, eval_episodes=1, ppo="sb3",
        ...          ppo_kwargs={"n_steps": 32, "batch_size": 32})
        >>> line = run_cell(g.cells()[0], g, tempfile.mkdtemp())
        >>> line["cell"], line["train"]["eval"]["episodes"]
        ('Pendulum-v1/oracle/-/seed0', 1)
    """
    import torch

    torch.set_num_threads(1)
    from gym_drex.fit.config import FitConfig
    from gym_drex.bench.train import Target, train_policy

    t0 = time.perf_counter()
    fit_info = None
    if cell.variant == "oracle":
        target = Target(cell.env_id, None, cell.env_id, {})
    else:
        from gym_drex.fit.pipeline import fit

        cfg = FitConfig.preset(cell.variant, **{**grid.fit, "seed": cell.seed, "noise": cell.noise})
        out = Path(workdir) / "models" / cell.key.replace("/", "__")
        res = fit(grid.demos_path(cell.env_id), config=cfg, out_dir=out, force=True)
        r = res.report
        fit_info = {"model_dir": str(out), "times_s": r["times_s"],
                    "pair_accuracy": r["pair_accuracy"], "pearson": r["held_out"]["pearson"],
                    "spearman": r["held_out"]["spearman"], "demo_returns": r["demo_returns"],
                    "idle": r["idle"], "config": r["config"],
                    **({"tries": r["tries"]} if "tries" in r else {})}  # fmt: skip
        target = Target(cell.env_id, str(out), cell.env_id, {})
    record = train_policy(target, timesteps=grid.timesteps, seed=grid.ppo_seed(cell),
                          eval_episodes=grid.eval_episodes, ppo=grid.ppo,
                          ppo_kwargs=grid.ppo_kwargs, select_every=grid.select_every,
                          select_episodes=grid.select_episodes,
                          rescore_episodes=grid.rescore_episodes,
                          ppo_tries=grid.ppo_tries, workers=ppo_workers)  # fmt: skip
    return {
        "cell": cell.key,
        "grid": grid.name,
        "env_id": cell.env_id,
        "variant": cell.variant,
        "noise": cell.noise,
        "seed": cell.seed,
        **({"ppo_seed": grid.ppo_seed(cell)} if grid.ppo_seed_offset else {}),
        "timesteps": grid.timesteps,
        "ppo": grid.ppo,
        **({"ppo_kwargs": grid.ppo_kwargs} if grid.ppo_kwargs else {}),
        "fingerprint": grid.fingerprint(cell),
        "fit": fit_info,
        "train": record,
        "wall_s": round(time.perf_counter() - t0, 1),
        "host": {"node": platform.node(), "cpus": os.cpu_count()},
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def append_line(results: str | os.PathLike, line: dict[str, Any]) -> None:
    """Append ``line`` as one JSON line to ``results`` (made with its folder if needed),
    flushed to disk before returning. A stop in the middle of an earlier write leaves a
    torn last line: the record starts on a fresh line, and readers skip the torn one.

    Example:
        >>> import pathlib, tempfile
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text('{"a": 1}\\n{"a": ')  # a stop while writing
        >>> append_line(p, {"a": 2})
        >>> p.read_text().splitlines()
        ['{"a": 1}', '{"a": ', '{"a": 2}']
    """
    results = Path(results)
    results.parent.mkdir(parents=True, exist_ok=True)
    with open(results, "a+b") as f:
        # A stop in the middle of a write leaves a torn last line without its
        # newline; start on a fresh line so the new record is not glued to it.
        f.seek(0, os.SEEK_END)
        if f.tell() > 0:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps(line) + "\n").encode())
        f.flush()
        os.fsync(f.fileno())


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _exit_with_parent(parent: int, every_s: float = 2.0) -> None:
    """End this process soon after ``parent`` is gone.

    A pool worker whose grid process was killed (SIGTERM, SIGKILL, a lost session)
    would otherwise train its cell to the end: hours of CPU whose result nobody can
    write, since only the parent appends to the results file. A daemon thread polls
    the parent pid; ``os._exit`` skips cleanup, which is safe because a worker writes
    nothing but its model folder, and a rerun refits that cell.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(3)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_local_worker(parent: int) -> None:
    _init_worker()
    _exit_with_parent(parent)


def _done_message(line: dict[str, Any]) -> str:
    """One progress line for a finished cell: the kept policy's true return first.

    With selection on (``select_every``), the cell's score is the kept policy's, so the
    line leads with it and gives the final policy's beside it; printing only the final
    one would misreport a cell whose last checkpoint fell.
    """
    train = line["train"]
    final = train["eval"]["true_mean"]
    head = f"done {line['cell']} in {line['wall_s']} s: "
    if "eval_selected" not in train:
        return head + f"true return {final:.1f}"
    kept = train["eval_selected"]["true_mean"]
    return head + f"true return {kept:.1f} (kept), {final:.1f} (final)"


def run_grid(
    grid: Grid,
    results: str | os.PathLike,
    *,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    workdir: str | os.PathLike = "runs",
    log=None,
    ppo_workers: int = 1,
) -> list[dict[str, Any]]:
    """Run every cell not yet in ``results``; returns the lines written now.

    ``workers`` cells run at once; each runs ``ppo_workers`` of its PPO tries
    (``ppo_tries``) at once, so a grid with two tries a cell can use two cores per
    cell (``workers=1, ppo_workers=2`` on two cores: each cell finishes in about the
    time of one PPO run). ``workers`` (None: the core count) is the local pool's size;
    on Ray without ``address`` it is the CPUs Ray is started with, and each cell asks
    for ``min(ppo_workers, ppo_tries)`` of them, so ``workers`` CPUs run
    ``workers // min(ppo_workers, ppo_tries)`` cells at once.

    A cell that fails is logged and does not stop the others; their lines are still
    written, and a :class:`RuntimeError` naming the failed cells is raised at the end
    (a rerun retries exactly those). An interrupt cancels the cells not yet started.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> g = Grid(name="doc", envs=["Pendulum-v1"], variants=["oracle"], noise=[],
        ...          seeds=[0], timesteps=64, demos={}, eval_episodes=1, ppo="sb3",
        ...          ppo_kwargs={"n_steps": 32, "batch_size": 32})
        >>> [line["cell"] for line in run_grid(g, d / "r.jsonl", workers=1, workdir=d)]
        ['Pendulum-v1/oracle/-/seed0']
        >>> run_grid(g, d / "r.jsonl", workers=1, workdir=d)  # done: nothing runs again
        []
    """
    if executor not in ("local", "ray"):
        raise ValueError(f"`executor` should be 'local' or 'ray'. Received {executor!r}")
    from gym_drex.bench.train import check_positive_int

    check_positive_int(ppo_workers, "ppo_workers")
    if workers is not None:
        check_positive_int(workers, "workers")
    results = Path(results)
    prints = {c.key: grid.fingerprint(c) for c in grid.cells()}
    configs = {c.key: grid.fit_config(c) for c in grid.cells()}
    done = done_cells(results, timesteps=grid.timesteps, ppo=grid.ppo, fingerprints=prints,
                      configs=configs)  # fmt: skip
    todo = [c for c in grid.cells() if c.key not in done]
    log = log or (lambda msg: None)
    log(f"{len(todo)} of {len(grid.cells())} cells to run")
    written: list[dict[str, Any]] = []
    failed: dict[str, BaseException] = {}
    if not todo:
        return written
    workdir = str(workdir)

    def finish(line: dict[str, Any]) -> None:
        append_line(results, line)
        written.append(line)
        log(_done_message(line))

    def fail(cell: Cell, exc: BaseException) -> None:
        failed[cell.key] = exc
        log(f"FAILED {cell.key}: {type(exc).__name__}: {exc}")

    if executor == "local":
        import concurrent.futures as cf
        import multiprocessing as mp

        n = min(len(todo), workers or max(1, os.cpu_count() or 1))
        pool = cf.ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"),
                                      initializer=_init_local_worker,
                                      initargs=(os.getpid(),))  # fmt: skip
        try:
            futures = {pool.submit(run_cell, c, grid, workdir, ppo_workers): c for c in todo}
            for fut in cf.as_completed(futures):
                try:
                    line = fut.result()
                except Exception as e:  # reported at the end; the rest go on
                    fail(futures[fut], e)
                else:
                    finish(line)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    else:
        try:
            import ray
        except ImportError as e:
            raise ImportError("`--executor ray` needs Ray: pip install 'gym-drex[ray]'") from e
        started_here = not ray.is_initialized()
        if started_here:
            if address:
                ray.init(address=address)
            else:
                ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False)
        cpus = min(ppo_workers, grid.ppo_tries)
        remote = ray.remote(num_cpus=cpus, max_retries=0)(_ray_cell)
        pending = {remote.remote(c, grid, workdir, ppo_workers): c for c in todo}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    cell = pending.pop(ref)
                    try:
                        line = ray.get(ref)
                    except Exception as e:
                        fail(cell, e)
                    else:
                        finish(line)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started_here:
                ray.shutdown()
    if failed:
        names = ", ".join(failed)
        raise RuntimeError(
            f"{len(failed)} of {len(todo)} cells failed ({names}); the {len(written)} that "
            f"finished are in {results}. Rerun to retry the failed ones."
        ) from next(iter(failed.values()))
    return written


def _ray_cell(cell: Cell, grid: Grid, workdir: str, ppo_workers: int = 1) -> dict[str, Any]:
    _init_worker()
    return run_cell(cell, grid, workdir, ppo_workers)


def read_results(
    paths: Iterable[str | os.PathLike], *, keep_all: bool = False
) -> list[dict[str, Any]]:
    """All complete lines of one or more results files, later duplicates winning
    (with ``keep_all``, every line in the order read, duplicates included).

    Example:
        >>> read_results([])
        []
    """
    rows: dict[str, dict[str, Any]] = {}
    every: list[dict[str, Any]] = []
    for p in paths:
        try:
            text = Path(p).read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"results file {str(p)!r} should be UTF-8 JSON lines: {e}") from None
        for line in text.splitlines():
            try:
                row = json.loads(line)
                rows[row["cell"] + "@" + row.get("grid", "")] = row
                every.append(row)
            except (json.JSONDecodeError, KeyError, TypeError):
                continue
    return every if keep_all else list(rows.values())
