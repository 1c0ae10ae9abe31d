"""The contract between the training half and the runtime half.

A reward model is an ONNX graph with

* input ``obs``: float32 ``[batch, obs_dim]`` (the *flattened* next observation s'),
* optional input ``act``: float32 ``[batch, act_dim]`` when the model uses actions,
* output ``reward``: float32 ``[batch]``,

plus the string ``metadata_props`` listed in :data:`META_KEYS`. A model folder adds
``card.json`` (see :data:`CARD_FILENAME`). Nothing here imports torch.

Observation spaces are described as JSON (:func:`space_to_json`) so a model can be
checked against an env before the first step, and Dict observations are flattened
with :func:`gymnasium.spaces.flatten` in the space's own key order.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = [
    "FORMAT_VERSION",
    "META_KEYS",
    "MODEL_FILENAME",
    "CARD_FILENAME",
    "space_to_json",
    "spaces_compatible",
    "flat_dim",
    "atomic_write",
    "atomic_dir",
    "sha256_file",
]

#: Version of the ONNX metadata / card.json format. Bump on incompatible change.
FORMAT_VERSION = 1

MODEL_FILENAME = "model.onnx"
CARD_FILENAME = "card.json"

#: ``metadata_props`` keys written by :mod:`gym_drex.fit.export` and read by
#: :class:`gym_drex.RewardModel`. Every value is a string; JSON where structured.
META_KEYS = {
    "format_version": "gym_drex.format_version",  # "1"
    "id": "gym_drex.id",  # "DREX-HalfCheetah-v0"
    "env_id": "gym_drex.env_id",  # "HalfCheetah-v5"
    "env_kwargs": "gym_drex.env_kwargs",  # JSON object for the runtime base env
    "obs_space": "gym_drex.obs_space",  # JSON, space_to_json(env.observation_space)
    "act_space": "gym_drex.act_space",  # JSON, space_to_json(env.action_space)
    "obs_dim": "gym_drex.obs_dim",  # "17": flattened observation size
    "act_dim": "gym_drex.act_dim",  # "6": flattened action size (0 if unused)
    "uses_action": "gym_drex.uses_action",  # "true" | "false"
    "reward_convention": "gym_drex.reward_convention",  # "next_obs": R(s'[, a])
    "gym_drex_version": "gym_drex.version",
}


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """Describe a Gymnasium space as a JSON-serialisable dict.

    Only what matters for a reward model is kept: the type, shape, dtype and (for
    Discrete and Dict) the size and sub-spaces. Bounds are left out on purpose, since
    they do not change the input layout.

    Example:
        >>> from gymnasium.spaces import Box, Discrete
        >>> space_to_json(Box(-1, 1, (3,)))
        {'type': 'Box', 'shape': [3], 'dtype': 'float32'}
        >>> space_to_json(Discrete(4))
        {'type': 'Discrete', 'n': 4}

    Raises:
        TypeError: for a space type a reward model cannot take.
    """
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": [int(n) for n in np.ravel(space.nvec)]}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "n": int(np.prod(space.shape))}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_to_json(s) for k, s in space.spaces.items()}}
    if isinstance(space, spaces.Tuple):
        return {"type": "Tuple", "spaces": [space_to_json(s) for s in space.spaces]}
    raise TypeError(
        f"`space` should be a Box, Discrete, MultiDiscrete, MultiBinary, Dict or Tuple "
        f"space. Received {type(space).__name__}"
    )


def spaces_compatible(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two :func:`space_to_json` descriptions give the same flattened layout.

    Dtypes of Box spaces are ignored (everything is fed to the model as float32).

    Example:
        >>> spaces_compatible({'type': 'Box', 'shape': [3], 'dtype': 'float64'},
        ...                   {'type': 'Box', 'shape': [3], 'dtype': 'float32'})
        True
    """

    def strip(d: Any) -> Any:
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k != "dtype"}
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d

    return strip(a) == strip(b)


def flat_dim(space: spaces.Space) -> int:
    """Size of ``space`` once flattened with :func:`gymnasium.spaces.flatten`.

    Example:
        >>> from gymnasium.spaces import Box, Dict, Discrete
        >>> flat_dim(Dict({"a": Box(0, 1, (2, 3)), "b": Discrete(4)}))
        10
    """
    return int(spaces.flatdim(space))


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file, as ``card.json`` records it for ``model.onnx``.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "x"
        >>> _ = p.write_bytes(b"")
        >>> sha256_file(p)[:8]
        'e3b0c442'
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file next to ``path`` and rename it over ``path`` on success.

    If the block raises (including KeyboardInterrupt) the temporary file is removed
    and ``path`` is left as it was, so a reader never sees a half-written file.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.txt"
        >>> with atomic_write(p, "w") as f:
        ...     _ = f.write("done")
        >>> p.read_text()
        'done'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        with os.fdopen(fd, mode) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, *, force: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it to ``path`` on success.

    Yields the temporary folder. On any exception it is deleted and ``path`` is left
    untouched. An existing ``path`` is refused unless ``force`` is true, in which case
    it is replaced only once the new folder is complete.

    Example:
        >>> import tempfile, pathlib
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "model"
        >>> with atomic_dir(out) as tmp:
        ...     _ = (tmp / "card.json").write_text("{}")
        >>> sorted(p.name for p in out.iterdir())
        ['card.json']

    Raises:
        FileExistsError: if ``path`` exists and ``force`` is false.
    """
    import shutil

    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(
            f"`out_dir` {str(path)!r} already exists; pass `force=True` to replace it"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; give the usual mode
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def dumps_json(obj: Any) -> str:
    """JSON with sorted keys, for metadata strings that must be reproducible.

    Example:
        >>> dumps_json({"b": 1, "a": [1, 2]})
        '{"a": [1, 2], "b": 1}'
    """
    return json.dumps(obj, sort_keys=True)
