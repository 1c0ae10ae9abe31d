"""The model store: bundled reward models and the ones a user installs.

A model is a folder holding ``model.onnx`` and ``card.json``. Two places hold them:

* the *bundled* folder, shipped with the package (``gym_drex/models`` in a wheel, the
  repository's top-level ``models/`` in a source checkout);
* the *user* store, ``$GYM_DREX_HOME/models`` (``GYM_DREX_HOME`` defaults to the
  platform's user data directory for ``gym-drex``).

Finding and listing models reads ``card.json`` only; it never starts onnxruntime, so
``import gym_drex`` stays cheap.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gym_drex._format import CARD_FILENAME, MODEL_FILENAME

__all__ = [
    "ModelEntry",
    "home_dir",
    "bundled_models_dir",
    "user_models_dir",
    "find_models",
    "sha256_file",
]

_PACKAGE_DIR = Path(__file__).resolve().parent


def home_dir() -> Path:
    """The gym-drex data folder: ``$GYM_DREX_HOME`` or the platform's user data dir.

    Example:
        >>> import os
        >>> os.environ["GYM_DREX_HOME"] = "/tmp/drex-home-example"
        >>> str(home_dir())
        '/tmp/drex-home-example'
        >>> del os.environ["GYM_DREX_HOME"]
    """
    env = os.environ.get("GYM_DREX_HOME")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_data_dir("gym-drex", appauthor=False))


def bundled_models_dir() -> Path:
    """Folder of the models that ship with the package.

    In an installed wheel this is ``gym_drex/models`` (pyproject force-includes the
    top-level ``models/`` there); in a source checkout it is the repository's
    ``models/`` next to the package.

    Example:
        >>> bundled_models_dir().name
        'models'
    """
    inside = _PACKAGE_DIR / "models"
    if inside.is_dir():
        return inside
    return _PACKAGE_DIR.parent / "models"


def user_models_dir() -> Path:
    """Folder of the user-installed models, ``home_dir() / "models"``.

    Example:
        >>> user_models_dir().name
        'models'
    """
    return home_dir() / "models"


@dataclass(frozen=True)
class ModelEntry:
    """One model folder found in the store.

    Attributes:
        id: the Gymnasium id it registers, e.g. ``"DREX-HalfCheetah-v0"``.
        env_id: the base Gymnasium env, e.g. ``"HalfCheetah-v5"``.
        env_kwargs: kwargs for the base env.
        path: the model folder.
        source: ``"bundled"`` or ``"user"``.
        card: the whole ``card.json``.

    Example:
        >>> e = ModelEntry("DREX-X-v0", "X-v0", {}, Path("m"), "user", {})
        >>> e.model_path.name
        'model.onnx'
    """

    id: str
    env_id: str
    env_kwargs: dict[str, Any]
    path: Path
    source: str
    card: dict[str, Any] = field(repr=False, compare=False)

    @property
    def model_path(self) -> Path:
        """Path of the folder's ``model.onnx``."""
        return self.path / MODEL_FILENAME


def _read_entry(folder: Path, source: str) -> ModelEntry | None:
    card_path = folder / CARD_FILENAME
    if not card_path.is_file() or not (folder / MODEL_FILENAME).is_file():
        return None
    try:
        card = json.loads(card_path.read_text(encoding="utf-8"))
        if not isinstance(card, dict):
            raise ValueError(f"should hold a JSON object. Received {type(card).__name__}")
        for key in ("id", "env_id"):
            if not isinstance(card.get(key), str) or not card[key]:
                raise ValueError(f"should have a non-empty string `{key}`")
        env_kwargs = card.get("env_kwargs") or {}
        if not isinstance(env_kwargs, dict):
            raise ValueError("`env_kwargs` should be a JSON object")
    except (OSError, ValueError) as e:
        warnings.warn(f"Skipping model folder {str(folder)!r}: {card_path.name} {e}", stacklevel=3)
        return None
    return ModelEntry(card["id"], card["env_id"], dict(env_kwargs), folder, source, card)


def find_models(source: str | None = None) -> list[ModelEntry]:
    """Every model folder in the bundled folder and the user store, bundled first.

    A folder without ``card.json`` and ``model.onnx`` is ignored; a folder with an
    unreadable card is skipped with a warning.

    Args:
        source: ``"bundled"``, ``"user"``, or None for both.

    Example:
        >>> import os, tempfile
        >>> os.environ["GYM_DREX_HOME"] = tempfile.mkdtemp()
        >>> find_models("user")
        []
        >>> del os.environ["GYM_DREX_HOME"]

    Raises:
        ValueError: if ``source`` is not one of the above.
    """
    if source not in (None, "bundled", "user"):
        raise ValueError(f"`source` should be 'bundled', 'user' or None. Received {source!r}")
    roots = []
    if source in (None, "bundled"):
        roots.append((bundled_models_dir(), "bundled"))
    if source in (None, "user"):
        roots.append((user_models_dir(), "user"))
    found = []
    for root, src in roots:
        if not root.is_dir():
            continue
        for folder in sorted(p for p in root.iterdir() if p.is_dir() and p.name[0] != "."):
            entry = _read_entry(folder, src)
            if entry is not None:
                found.append(entry)
    return found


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
