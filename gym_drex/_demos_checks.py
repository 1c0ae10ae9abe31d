"""The checks behind :class:`~gym_drex.demos.Demonstrations`: its fields, and the keys of
a ``demos.npz`` file.

:func:`validate_fields` checks one set of fields against each other (shapes against
``lengths``, dtypes, finite values, flags only on an episode's last step, JSON
metadata, the recorded spaces) and returns them normalised; :func:`read_npz` and
:func:`parse_raw` read a file without unpickling anything and check its key names
(suggesting the nearest one, :data:`ALIASES` first), its schema version and its 0-d
string keys. Every error is a :class:`DemonstrationsError` that names the file, the
key, what was expected and what was found.
"""

from __future__ import annotations

import difflib
import json
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from gym_drex._format import space_to_json, spaces_compatible

__all__ = [
    "SCHEMA_VERSION",
    "REQUIRED",
    "ARRAYS_OPTIONAL",
    "JSON_KEYS",
    "DemonstrationsError",
    "suggest",
    "as_array",
    "validate_fields",
    "check_acts_space",
    "check_env",
    "is_flat_box",
    "read_npz",
    "parse_raw",
]

#: Version of the demos.npz layout written by :meth:`Demonstrations.save`.
SCHEMA_VERSION = 1

REQUIRED = ("obs", "acts", "lengths", "env_id", "schema_version")
ARRAYS_OPTIONAL = ("rews", "terminations", "truncations")
JSON_KEYS = ("env_kwargs", "obs_space", "act_space", "meta")
KNOWN = REQUIRED + ARRAYS_OPTIONAL + JSON_KEYS

# Names other libraries use for the same data (D4RL, Minari, imitation, RLDS), tried
# before difflib, which cannot see that "observations" means "obs".
ALIASES = {
    "observations": "obs",
    "observation": "obs",
    "states": "obs",
    "actions": "acts",
    "action": "acts",
    "rewards": "rews",
    "reward": "rews",
    "rew": "rews",
    "episode_lengths": "lengths",
    "ep_lens": "lengths",
    "lens": "lengths",
    "terminals": "terminations",
    "terminated": "terminations",
    "dones": "terminations",
    "timeouts": "truncations",
    "truncated": "truncations",
    "env": "env_id",
    "env_name": "env_id",
    "version": "schema_version",
}


class DemonstrationsError(ValueError):
    """A demos file or :class:`Demonstrations` object is malformed or does not fit an env.

    A subclass of :class:`ValueError`; the message names the file, the key, what was
    expected and what was found.

    Example:
        >>> issubclass(DemonstrationsError, ValueError)
        True
    """

    __module__ = "gym_drex.demos"  # its public home, as tracebacks name it


def suggest(name: str, candidates: Sequence[str]) -> str | None:
    """The candidate ``name`` most likely means: another library's name for it
    (:data:`ALIASES`), else the nearest spelling; None when nothing is near.

    Example:
        >>> suggest("observations", REQUIRED), suggest("lenghts", REQUIRED)
        ('obs', 'lengths')
    """
    low = name.lower()
    if low in ALIASES and ALIASES[low] in candidates:
        return ALIASES[low]
    match = difflib.get_close_matches(low, list(candidates), n=1, cutoff=0.6)
    return match[0] if match else None


def _space_json_flatdim(desc: Mapping[str, Any]) -> int:
    """Flattened size of a :func:`space_to_json` description."""
    kind = desc.get("type")
    if kind == "Box":
        return int(np.prod(desc["shape"], dtype=np.int64))
    if kind in ("Discrete", "MultiBinary"):
        return int(desc["n"])
    if kind == "MultiDiscrete":
        return int(sum(desc["nvec"]))
    if kind == "Dict":
        return sum(_space_json_flatdim(s) for s in desc["spaces"].values())
    if kind == "Tuple":
        return sum(_space_json_flatdim(s) for s in desc["spaces"])
    raise ValueError(f"unknown space type {kind!r}")


def _is_numeric(a: np.ndarray) -> bool:
    return a.dtype.kind in "biuf"


def as_array(name: str, value: Any, where: str) -> np.ndarray:
    """``value`` as a plain (not object) array; the error names ``name`` in ``where``.

    Example:
        >>> as_array("acts", [[0.5], [1.0]], "episode 0").shape
        (2, 1)
    """
    if isinstance(value, np.ndarray):
        arr = value
    else:
        try:
            arr = np.asarray(value)
        except ValueError as e:  # ragged nested lists
            raise DemonstrationsError(
                f"`{name}` in {where} could not be turned into an array ({e}); "
                f"concatenate the episodes into one rectangular array"
            ) from None
    if arr.dtype == object:
        raise DemonstrationsError(
            f"`{name}` in {where} is an object array; gym-drex stores only plain numeric "
            f"arrays (no pickled data). Convert it with np.asarray(..., dtype=np.float32)"
        )
    return arr


def _check_finite(name: str, arr: np.ndarray, where: str) -> None:
    if arr.dtype.kind != "f":
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        flat = np.flatnonzero(bad.reshape(len(arr), -1).any(axis=1)) if arr.ndim else [0]
        kinds = []
        if np.isnan(arr).any():
            kinds.append("NaN")
        if np.isinf(arr).any():
            kinds.append("inf")
        raise DemonstrationsError(
            f"`{name}` in {where} contains {' and '.join(kinds)} "
            f"({int(bad.sum())} values, first in row {int(flat[0])}); "
            f"expected finite values only"
        )


def validate_fields(f: dict[str, Any], where: str) -> dict[str, Any]:
    """Check one set of fields for internal consistency; return them normalised.

    ``lengths`` becomes int64, integer actions int64, 0/1 flags bool and integer
    rewards float64.

    Args:
        f: the fields of :class:`~gym_drex.demos.Demonstrations` (``obs``, ``acts``,
            ``lengths``, ``env_id``, and the optional ones, None when absent).
        where: the name used in messages (a file name, or ``"<memory>"``).

    Example:
        >>> f = {"obs": np.zeros((3, 2)), "acts": np.zeros((2, 1)), "lengths": [2.0],
        ...      "env_id": "Pendulum-v1"}
        >>> validate_fields(f, "demos.npz")["lengths"]
        array([2])
        >>> validate_fields({**f, "lengths": [3]}, "demos.npz")
        Traceback (most recent call last):
        ...
        gym_drex.demos.DemonstrationsError: `obs` in demos.npz has 3 rows, but `lengths` ...

    Raises:
        DemonstrationsError: on the first inconsistency found.
    """
    out = dict(f)
    # lengths first: every other shape is measured against it.
    lengths = _check_lengths(f["lengths"], where)
    out["lengths"] = lengths
    n_eps, n_steps = len(lengths), int(lengths.sum())
    counts = f"{n_eps} episode{'s' if n_eps != 1 else ''}, {n_steps} steps"
    obs = _check_obs(f["obs"], where, n_steps + n_eps, counts)
    out["acts"] = acts = _check_acts(f["acts"], where, n_steps, counts)
    ends = np.cumsum(lengths) - 1  # index of each episode's last step
    for key in ARRAYS_OPTIONAL:
        if f.get(key) is not None:
            out[key] = _check_per_step(key, f[key], where, lengths, ends, counts)
    env_id = f["env_id"]
    if not isinstance(env_id, str) or not env_id:
        raise DemonstrationsError(
            f"`env_id` in {where} should be a non-empty string (a Gymnasium id), but is {env_id!r}"
        )
    _check_json_fields(f, where)
    if f.get("obs_space") is not None:
        try:
            d = _space_json_flatdim(f["obs_space"])
        except (KeyError, TypeError, ValueError) as e:
            raise DemonstrationsError(
                f"`obs_space` in {where} is not a space description "
                f"(gym_drex._format.space_to_json): {e}"
            ) from None
        if d != obs.shape[1]:
            raise DemonstrationsError(
                f"`obs` in {where} has {obs.shape[1]} columns, but its `obs_space` "
                f"({f['obs_space']['type']}) flattens to {d}"
            )
    if f.get("act_space") is not None:
        check_acts_space(acts, f["act_space"], where, "its `act_space`")
    return out


def _check_lengths(value: Any, where: str) -> np.ndarray:
    lengths = as_array("lengths", value, where)
    if lengths.ndim != 1:
        raise DemonstrationsError(
            f"`lengths` in {where} should be 1-D (one entry per episode), "
            f"but has shape {lengths.shape}"
        )
    if lengths.size == 0:
        raise DemonstrationsError(f"{where} contains no episodes: `lengths` is empty")
    whole_floats = (lengths.dtype.kind == "f" and np.all(np.isfinite(lengths))
                    and np.all(lengths == np.round(lengths)))  # fmt: skip
    if lengths.dtype.kind not in "iu" and not whole_floats:  # whole floats: cast below
        raise DemonstrationsError(
            f"`lengths` in {where} should be integers, but has dtype {lengths.dtype}"
        )
    lengths = lengths.astype(np.int64)
    if (lengths < 1).any():
        i = int(np.flatnonzero(lengths < 1)[0])
        raise DemonstrationsError(
            f"`lengths` in {where}: episode {i} has {int(lengths[i])} steps; "
            f"every episode needs at least 1 step"
        )
    return lengths


def _check_obs(value: Any, where: str, rows: int, counts: str) -> np.ndarray:
    obs = as_array("obs", value, where)
    if not _is_numeric(obs):
        raise DemonstrationsError(
            f"`obs` in {where} should be a numeric array, but has dtype {obs.dtype}"
        )
    if obs.ndim != 2:
        raise DemonstrationsError(
            f"`obs` in {where} should be 2-D (rows, obs_dim), but has shape {obs.shape}; "
            f"flatten each observation with gymnasium.spaces.flatten and record the space "
            f"in `obs_space`"
        )
    if obs.shape[0] != rows:
        raise DemonstrationsError(
            f"`obs` in {where} has {obs.shape[0]} rows, but `lengths` ({counts}) needs "
            f"{rows}: T_i + 1 observations per episode, the first included"
        )
    if obs.shape[1] == 0:
        raise DemonstrationsError(f"`obs` in {where} has 0 columns")
    _check_finite("obs", obs, where)
    return obs


def _check_acts(value: Any, where: str, n_steps: int, counts: str) -> np.ndarray:
    acts = as_array("acts", value, where)
    if acts.ndim == 0 or acts.shape[0] != n_steps:
        found = "a scalar" if acts.ndim == 0 else f"{acts.shape[0]} rows"
        raise DemonstrationsError(
            f"`acts` in {where} has {found}, but `lengths` ({counts}) needs {n_steps}: "
            f"one action per step"
        )
    if acts.dtype.kind in "iub":
        acts = acts.astype(np.int64, copy=False)
    elif acts.dtype.kind != "f":
        raise DemonstrationsError(
            f"`acts` in {where} should be float (Box actions) or integer (Discrete "
            f"actions), but has dtype {acts.dtype}"
        )
    _check_finite("acts", acts, where)
    return acts


def _check_per_step(key: str, value: Any, where: str, lengths: np.ndarray, ends: np.ndarray,
                    counts: str) -> np.ndarray:  # fmt: skip
    """``rews``, ``terminations`` or ``truncations``: one value per step; a flag may be
    set only on an episode's last step."""
    n_steps = int(lengths.sum())
    arr = as_array(key, value, where)
    if arr.shape != (n_steps,):
        raise DemonstrationsError(
            f"`{key}` in {where} has shape {arr.shape}, but `lengths` ({counts}) "
            f"needs ({n_steps},): one value per step"
        )
    if key == "rews":
        if not _is_numeric(arr):
            raise DemonstrationsError(
                f"`rews` in {where} should be float, but has dtype {arr.dtype}"
            )
        _check_finite("rews", arr, where)
        return arr.astype(np.float64, copy=False) if arr.dtype.kind != "f" else arr
    if arr.dtype != bool:
        if not (_is_numeric(arr) and np.isin(arr, (0, 1)).all()):
            raise DemonstrationsError(
                f"`{key}` in {where} should be bool, but has dtype {arr.dtype}"
            )
        arr = arr.astype(bool)
    mid = arr.copy()
    mid[ends] = False
    if mid.any():
        step = int(np.flatnonzero(mid)[0])
        ep = int(np.searchsorted(ends, step))
        start = int(ends[ep] - lengths[ep] + 1)
        raise DemonstrationsError(
            f"`{key}` in {where} is True at step {step - start} of episode {ep}, "
            f"which has {int(lengths[ep])} steps; only an episode's last step may "
            f"end it"
        )
    return arr


def _check_json_fields(f: dict[str, Any], where: str) -> None:
    for key in JSON_KEYS:
        value = f.get(key)
        if value is None:
            continue
        if not isinstance(value, dict):
            raise DemonstrationsError(
                f"`{key}` in {where} should be a dict, but is a {type(value).__name__}"
            )
        try:
            json.dumps(value)
        except (TypeError, ValueError) as e:
            raise DemonstrationsError(
                f"`{key}` in {where} should be JSON-serialisable ({e})"
            ) from None


def check_acts_space(acts: np.ndarray, desc: Mapping[str, Any], where: str, what: str) -> None:
    """Raise unless ``acts`` fit the action space described by ``desc`` (from
    :func:`~gym_drex._format.space_to_json`), which the message calls ``what``.

    Example:
        >>> check_acts_space(np.array([0, 3]), {"type": "Discrete", "n": 2}, "demos.npz",
        ...                  "its `act_space`")
        Traceback (most recent call last):
        ...
        gym_drex.demos.DemonstrationsError: `acts` in demos.npz holds values in [0, 3], ...
    """
    kind = desc.get("type")
    if kind == "Box":
        shape = tuple(desc["shape"])
        if acts.shape[1:] != shape:
            raise DemonstrationsError(
                f"`acts` in {where} has per-step shape {acts.shape[1:]}, but {what} "
                f"is a Box of shape {shape}"
            )
    elif kind == "Discrete":
        if acts.ndim != 1 or acts.dtype.kind not in "iu":
            raise DemonstrationsError(
                f"`acts` in {where} has shape {acts.shape} and dtype {acts.dtype}, but "
                f"{what} is Discrete({desc['n']}): expected a 1-D integer array"
            )
        start = int(desc.get("start", 0))
        lo, hi = int(acts.min()), int(acts.max())
        if lo < start or hi >= start + int(desc["n"]):
            raise DemonstrationsError(
                f"`acts` in {where} holds values in [{lo}, {hi}], but {what} is "
                f"Discrete({desc['n']}) with values in [{start}, {start + int(desc['n']) - 1}]"
            )
    elif kind == "MultiDiscrete":
        shape = (len(desc["nvec"]),)
        if acts.shape[1:] != shape:
            raise DemonstrationsError(
                f"`acts` in {where} has per-step shape {acts.shape[1:]}, but {what} "
                f"is MultiDiscrete of shape {shape}"
            )




def read_npz(path: Path) -> dict[str, Any]:
    """Every key of a demos file, as arrays; nothing is unpickled.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "demos.npz"
        >>> np.savez(p, obs=np.zeros((3, 2)))
        >>> sorted(read_npz(p))
        ['obs']

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        DemonstrationsError: if it is not an .npz archive or holds an object array.
    """
    where = path.name
    if not path.exists():
        raise FileNotFoundError(f"demos file {str(path)!r} does not exist")
    if path.is_dir():
        raise DemonstrationsError(f"demos file {str(path)!r} is a folder, not an .npz file")
    if not zipfile.is_zipfile(path):
        raise DemonstrationsError(
            f"{where} is not an .npz archive (np.savez / Demonstrations.save writes one)"
        )
    raw: dict[str, Any] = {}
    try:
        npz = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise DemonstrationsError(f"{where} could not be read as an .npz archive: {e}") from None
    with npz:
        keys = list(npz.files)
        for key in keys:
            try:
                raw[key] = npz[key]
            except ValueError as e:
                if "allow_pickle" in str(e) or "Object arrays" in str(e):
                    raise DemonstrationsError(
                        f"`{key}` in {where} is an object array (pickled data); gym-drex "
                        f"never unpickles. Store plain numeric arrays, and strings as 0-d "
                        f"str arrays"
                    ) from None
                raise DemonstrationsError(f"`{key}` in {where} could not be read: {e}") from None
    return raw


def parse_raw(raw: dict[str, Any], where: str) -> dict[str, Any]:
    """Check the key names, ``schema_version`` and 0-d string keys of a loaded file, and
    return its fields (JSON keys decoded), for :func:`validate_fields`.

    Example:
        >>> raw = {"obs": np.zeros((3, 2)), "acts": np.zeros((2, 1)), "lengths": np.array([2]),
        ...        "env_id": np.array("Pendulum-v1"), "schema_version": np.array(1)}
        >>> parse_raw(raw, "demos.npz")["env_id"]
        'Pendulum-v1'
        >>> raw["observations"] = raw.pop("obs")
        >>> parse_raw(raw, "demos.npz")
        Traceback (most recent call last):
        ...
        gym_drex.demos.DemonstrationsError: demos.npz: unknown key `observations` (did ...

    Raises:
        DemonstrationsError: naming the unknown, misspelt or missing keys, or a wrong
            schema version or string key.
    """
    unknown = [k for k in raw if k not in KNOWN]
    missing = [k for k in REQUIRED if k not in raw]
    if unknown or missing:
        parts = []
        for k in unknown:
            s = suggest(k, KNOWN)
            hint = f" (did you mean `{s}`?)" if s else ""  # no "?." once a period follows
            parts.append(f"unknown key `{k}`{hint}")
        for k in missing:
            if not any(suggest(u, KNOWN) == k for u in unknown):
                parts.append(f"missing required key `{k}`")
        raise DemonstrationsError(
            f"{where}: " + "; ".join(parts) + f". Expected keys: required "
            f"{', '.join(REQUIRED)}; optional {', '.join(ARRAYS_OPTIONAL + JSON_KEYS)}. "
            f"Found: {', '.join(sorted(raw))}"
        )

    version = raw["schema_version"]
    if version.ndim != 0 or version.dtype.kind not in "iu":
        raise DemonstrationsError(
            f"`schema_version` in {where} should be a 0-d integer ({SCHEMA_VERSION}), but "
            f"has dtype {version.dtype} and shape {version.shape}"
        )
    if int(version) != SCHEMA_VERSION:
        newer = " (written by a newer gym-drex; upgrade it)" if int(version) > 1 else ""
        raise DemonstrationsError(
            f"`schema_version` in {where} is {int(version)}, but this gym-drex reads "
            f"version {SCHEMA_VERSION}{newer}"
        )

    def text(key: str) -> str:
        a = raw[key]
        if a.ndim != 0 or a.dtype.kind not in "US":
            raise DemonstrationsError(
                f"`{key}` in {where} should be a 0-d string array, but has dtype "
                f"{a.dtype} and shape {a.shape}"
            )
        return a.item().decode() if a.dtype.kind == "S" else str(a.item())

    fields: dict[str, Any] = {k: raw[k] for k in ("obs", "acts", "lengths")}
    fields.update({k: raw[k] for k in ARRAYS_OPTIONAL if k in raw})
    fields["env_id"] = text("env_id")
    for key in JSON_KEYS:
        if key in raw:
            try:
                fields[key] = json.loads(text(key))
            except json.JSONDecodeError as e:
                raise DemonstrationsError(f"`{key}` in {where} is not valid JSON: {e}") from None
    return fields


def check_env(demos: Any, env: Any, source: str) -> None:
    """Raise unless ``demos`` (a :class:`~gym_drex.demos.Demonstrations`) fit ``env``'s
    observation and action spaces; warn when the env's id differs from the demos' or
    actions lie outside its bounds. ``source`` names the demos in messages.

    Example:
        >>> import gymnasium as gym
        >>> from gym_drex.demos import Demonstrations
        >>> d = Demonstrations(np.zeros((3, 3)), np.zeros((2, 1)), [2], "Pendulum-v1")
        >>> check_env(d, gym.make("Pendulum-v1"), "demos.npz")  # they fit: no error
        >>> wrong = Demonstrations(np.zeros((3, 3)), np.zeros(2, int), [2], "CartPole-v1")
        >>> check_env(wrong, gym.make("CartPole-v1"), "demos.npz")
        Traceback (most recent call last):
        ...
        gym_drex.demos.DemonstrationsError: `obs` in demos.npz has 3 columns, but ...
    """
    name = env.spec.id if getattr(env, "spec", None) is not None else type(env).__name__
    if getattr(env, "spec", None) is not None and env.spec.id != demos.env_id.split(":")[-1]:
        warnings.warn(
            f"`env_id` in {source} is {demos.env_id!r}, but the env checked against is {name!r}",
            stacklevel=4,
        )
    obs_space, act_space = env.observation_space, env.action_space
    d = spaces.flatdim(obs_space)
    if d != demos.obs_dim:
        raise DemonstrationsError(
            f"`obs` in {source} has {demos.obs_dim} columns, but {name} observations "
            f"have {d}" + (" once flattened" if not is_flat_box(obs_space) else "")
        )
    if demos.obs_space is not None:
        theirs = space_to_json(obs_space)
        if not spaces_compatible(demos.obs_space, theirs):
            raise DemonstrationsError(
                f"`obs_space` in {source} is {demos.obs_space}, but {name}'s observation "
                f"space is {theirs}"
            )
    check_acts_space(demos.acts, space_to_json(act_space), source, f"{name}'s action space")
    if isinstance(act_space, spaces.Box) and demos.acts.size:
        outside = (demos.acts < act_space.low - 1e-6) | (demos.acts > act_space.high + 1e-6)
        if outside.any():
            row = int(np.flatnonzero(outside.reshape(len(demos.acts), -1).any(axis=1))[0])
            warnings.warn(
                f"`acts` in {source}: {outside.mean():.1%} of the action values lie "
                f"outside {name}'s action bounds (first at row {row}: "
                f"{demos.acts[row].tolist()} against low {act_space.low.tolist()}, high "
                f"{act_space.high.tolist()}). The env clips such actions, and behaviour "
                f"cloning, which squashes into the bounds, cannot reproduce them",
                stacklevel=4,
            )


def is_flat_box(space: spaces.Space) -> bool:
    """Whether ``space`` is a 1-D Box, whose samples need no flattening.

    Example:
        >>> is_flat_box(spaces.Box(0, 1, (3,))), is_flat_box(spaces.Box(0, 1, (2, 2)))
        (True, False)
    """
    return isinstance(space, spaces.Box) and len(space.shape) == 1
