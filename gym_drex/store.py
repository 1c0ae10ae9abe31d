"""The model store: bundled reward models and the ones a user installs.

A model is a folder holding ``model.onnx`` and ``card.json``. Two places hold them:

* the *bundled* folder, shipped with the package (``gym_drex/models`` in a wheel, the
  repository's top-level ``models/`` in a source checkout);
* the *user* store, ``$GYM_DREX_HOME/models`` (``GYM_DREX_HOME`` defaults to the
  platform's user data directory for ``gym-drex``).

Finding and listing models reads ``card.json`` only; it never starts onnxruntime, so
``import gym_drex`` stays cheap.

The store knows nothing of Gymnasium ids: :mod:`gym_drex.registration` reads it (and
imports it), and :func:`install` and :func:`remove` tell the functions in
``_change_listeners`` (registration's, added when it is imported) what changed, so the
ids follow the store within the process.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gym_drex._archive import ARCHIVE_SUFFIXES, extract
from gym_drex._base_env import base_max_episode_steps, require_env_module
from gym_drex._format import (
    CARD_FILENAME,
    FORMAT_VERSION,
    MODEL_FILENAME,
    atomic_dir,
    sha256_file,  # noqa: F401 - it lived here before 1.0; gym_drex._format has it now
)

__all__ = [
    "ModelEntry",
    "ModelNotFound",
    "home_dir",
    "bundled_models_dir",
    "user_models_dir",
    "find_models",
    "get_model",
    "install",
    "remove",
]

_PACKAGE_DIR = Path(__file__).resolve().parent

#: Called after :func:`install` or :func:`remove` changed the user store, with the
#: removed model folder (None after an install).
_change_listeners: list[Callable[[Path | None], None]] = []


def _changed(removed: Path | None = None) -> None:
    for listener in _change_listeners:
        listener(removed)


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
    if env:  # absolute: registered ids record model paths that must not depend on cwd
        return Path(env).expanduser().absolute()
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
        """Path of the folder's ``model.onnx``.

        Example:
            >>> ModelEntry("DREX-X-v0", "X-v0", {}, Path("m"), "user", {}).model_path
            PosixPath('m/model.onnx')
        """
        return self.path / MODEL_FILENAME

    @property
    def correlation(self) -> float | None:
        """Held-out correlation of learned vs true return (``metrics.pearson``), if any.

        Example:
            >>> card = {"metrics": {"pearson": 0.97}}
            >>> ModelEntry("DREX-X-v0", "X-v0", {}, Path("m"), "user", card).correlation
            0.97
        """
        metrics = self.card.get("metrics") or {}
        value = metrics.get("pearson", metrics.get("spearman"))
        return float(value) if isinstance(value, (int, float)) else None

    @property
    def size(self) -> int:
        """Bytes of all files in the folder.

        Example:
            >>> import tempfile
            >>> d = Path(tempfile.mkdtemp())
            >>> _ = (d / "model.onnx").write_bytes(b"1234")
            >>> ModelEntry("DREX-X-v0", "X-v0", {}, d, "user", {}).size
            4
        """
        return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())


def _parse_card(folder: Path, source: str) -> ModelEntry:
    """The entry of a folder holding model.onnx and card.json; ValueError if unusable."""
    card_path = folder / CARD_FILENAME
    card = json.loads(card_path.read_text(encoding="utf-8"))
    if not isinstance(card, dict):
        raise ValueError(f"should hold a JSON object. Received {type(card).__name__}")
    for key in ("id", "env_id"):
        if not isinstance(card.get(key), str) or not card[key]:
            raise ValueError(f"should have a non-empty string `{key}`. Received {card.get(key)!r}")
    _check_id(card["id"], "`id`")
    env_kwargs = card.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"`env_kwargs` should be a JSON object. Received {env_kwargs!r}")
    limit = card.get("max_episode_steps")
    if limit is not None and (type(limit) is not int or limit <= 0):
        raise ValueError(f"`max_episode_steps` should be a positive integer. Received {limit!r}")
    return ModelEntry(card["id"], card["env_id"], dict(env_kwargs), folder, source, card)


def _read_entry(folder: Path, source: str) -> ModelEntry | None:
    """``_parse_card``, or None with a warning naming the folder if the card is unusable."""
    card_path = folder / CARD_FILENAME
    if not card_path.is_file() or not (folder / MODEL_FILENAME).is_file():
        return None
    try:
        return _parse_card(folder, source)
    except (OSError, ValueError) as e:
        warnings.warn(f"Skipping model folder {str(folder)!r}: {card_path.name} {e}", stacklevel=3)
        return None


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


class ModelNotFound(KeyError):
    """No model in the store has the id asked for (a KeyError, so ``except KeyError``
    catches it too).

    Example:
        >>> try:
        ...     get_model("DREX-NoSuchThing-v0")
        ... except KeyError as e:
        ...     print(type(e).__name__)
        ModelNotFound
    """

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def get_model(model_id: str) -> ModelEntry:
    """The store entry of ``model_id`` (a user model shadows a bundled one).

    Example:
        >>> get_model("DREX-NoSuchThing-v0")
        Traceback (most recent call last):
        ...
        gym_drex.store.ModelNotFound: No model `DREX-NoSuchThing-v0` in the store...

    Raises:
        ModelNotFound: naming the closest id when there is one.
    """
    import difflib

    if not isinstance(model_id, str):
        raise TypeError(f"`model_id` should be a str. Received {type(model_id).__name__}")
    entries = find_models()
    for entry in reversed(entries):  # user models come last and win
        if entry.id == model_id:
            return entry
    ids = sorted({e.id for e in entries})
    close = difflib.get_close_matches(model_id, ids, n=1)
    hint = f" Did you mean: `{close[0]}`?" if close else f" Installed: {ids}"
    raise ModelNotFound(f"No model `{model_id}` in the store ({user_models_dir()}).{hint}")


# ------------------------------------------------------------------ install
def _model_root(folder: Path, source: Path) -> Path:
    """The folder holding model.onnx: ``folder`` itself or its single sub-folder."""
    if (folder / MODEL_FILENAME).is_file():
        return folder
    subs = [p for p in folder.iterdir() if not p.name.startswith((".", "__MACOSX"))]
    if len(subs) == 1 and subs[0].is_dir() and (subs[0] / MODEL_FILENAME).is_file():
        return subs[0]
    raise FileNotFoundError(
        f"`source` {str(source)!r} should hold {MODEL_FILENAME} and {CARD_FILENAME} at its top "
        f"level or in one folder. Found {sorted(p.name for p in subs)}"
    )




def _card_for_bare_onnx(
    onnx_path: Path, env_id: str | None, model_id: str | None, source: Path
) -> dict:
    from gym_drex.reward_model import RewardModel

    model = RewardModel.load(onnx_path)
    env_id = env_id or model.env_id
    if not env_id:
        raise ValueError(
            f"`env_id` should name the env of {str(source)!r}: the file records "
            f"none. Received None"
        )
    model_id = model_id or model.id or _default_id(env_id)
    from gym_drex import __version__

    return {
        "schema_version": FORMAT_VERSION,
        "id": model_id,
        "env_id": env_id,
        "env_kwargs": model.env_kwargs,
        "max_episode_steps": base_max_episode_steps(env_id, load=True),
        "obs_space": model.obs_space,
        "act_space": model.act_space,
        "uses_action": model.uses_action,
        "fit_config": None,
        "seed": None,
        "metrics": {},
        "sha256": sha256_file(onnx_path),
        "gym_drex_version": model.metadata.get("gym_drex.version", __version__),
        "installed_from": onnx_path.name,
    }


def _default_id(env_id: str) -> str:
    from gymnasium.envs.registration import parse_env_id

    _, name, _ = parse_env_id(env_id.split(":")[-1])
    return f"DREX-{name}-v0"


def _check_id(model_id: Any, what: str) -> None:
    """Raise unless ``model_id`` is a versioned Gymnasium id without a namespace."""
    import gymnasium as gym
    from gymnasium.envs.registration import parse_env_id

    try:
        ns, _, version = parse_env_id(model_id) if isinstance(model_id, str) else (1, 0, None)
    except gym.error.Error:
        ns, version = None, None
    if not model_id or ns is not None or version is None or not re.fullmatch(r"[\w.-]+", model_id):
        raise ValueError(
            f"{what} should look like 'DREX-<Env>-v<k>': letters, digits, '_', '.' and '-', "
            f"with a version and no namespace. Received {model_id!r}"
        )


def _verify(folder: Path, source: Path, *, bare: bool = False) -> dict:
    """Check the card, the sha256, that the model loads and that its env fits it."""
    import gymnasium as gym

    from gym_drex.reward_model import RewardModel

    card_path = folder / CARD_FILENAME
    if not card_path.is_file():
        raise FileNotFoundError(
            f"`source` {str(source)!r} should hold {CARD_FILENAME} next to {MODEL_FILENAME} "
            f"(or install a bare .onnx file, with `env_id`)"
        )
    try:
        entry = _parse_card(folder, "user")
    except (OSError, ValueError) as e:
        raise ValueError(f"{CARD_FILENAME} of `source` {str(source)!r} {e}") from None
    card = entry.card
    want = card.get("sha256")
    if not isinstance(want, str) or len(want) != 64:
        raise ValueError(
            f"`sha256` in {CARD_FILENAME} of {str(source)!r} should be the 64-hex-digit sha256 "
            f"of {MODEL_FILENAME}. Received {want!r}"
        )
    model = RewardModel.load(folder)  # checks the sha256, the metadata and finite output
    where = "`env_id`" if bare else f"`env_id` in {CARD_FILENAME} of {str(source)!r}"
    require_env_module(entry.env_id, where)  # names the extra that installs it
    try:
        env = gym.make(entry.env_id, **entry.env_kwargs)
    except gym.error.Error as e:
        raise ValueError(
            f"`env_id` {entry.env_id!r} "
            + ("(given, or read from the .onnx file's metadata)" if bare
               else f"in {CARD_FILENAME} of {str(source)!r}")
            + f" cannot be made: {e}"
        ) from None
    try:
        model.check_spaces(env)
    finally:
        env.close()
    return card


def install(
    source: str | os.PathLike,
    *,
    env_id: str | None = None,
    model_id: str | None = None,
    force: bool = False,
) -> ModelEntry:
    """Verify a model and copy it into the user store; it registers on next import.

    Args:
        source: a model folder, a ``.zip`` / ``.tar.gz`` of one, or a bare ``.onnx``.
        env_id: the base env of a bare ``.onnx`` (default: its metadata's ``env_id``).
        model_id: the id to install under (default: the card's; for a bare ``.onnx``,
            its metadata's, else ``DREX-<Env>-v0``). Given for a folder or archive, it
            rewrites the installed copy's card; the source is not touched.
        force: replace a model with the same id (a user model) or shadow it (bundled).

    Returns:
        The installed entry. The id is also registered in this process right away.

    Example:
        >>> import os, tempfile, pathlib
        >>> from gym_drex.testing import write_model_folder
        >>> os.environ["GYM_DREX_HOME"] = tempfile.mkdtemp()
        >>> src = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "m",
        ...                          model_id="DREX-DocCheetah-v0")
        >>> install(src).id
        'DREX-DocCheetah-v0'
        >>> remove("DREX-DocCheetah-v0").name
        'DREX-DocCheetah-v0'
        >>> del os.environ["GYM_DREX_HOME"]

    Raises:
        FileNotFoundError: if ``source`` or its model.onnx / card.json is missing.
        FileExistsError: if the id is taken and ``force`` is false.
        ValueError: if verification fails (sha256, loading, spaces, unsafe archive).
    """
    import tempfile

    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(
            f"`source` should be a path (str or os.PathLike). Received {type(source).__name__}"
        )
    if model_id is not None:  # named as the flag, not as the card it would be written to
        _check_id(model_id, "`model_id`")
    source = Path(source).expanduser()
    if not source.exists():
        raise FileNotFoundError(
            f"`source` should be a model folder, a .zip/.tar.gz of one or a .onnx file. "
            f"{str(source)!r} does not exist"
        )
    with tempfile.TemporaryDirectory(prefix="gym-drex-install-") as tmp:
        folder, bare = _staged(source, Path(tmp) / "model", env_id, model_id)
        if not bare and env_id is not None:
            raise ValueError(
                f"`env_id` names the env of a bare .onnx file; {str(source)!r} has "
                f"a {CARD_FILENAME}, whose `env_id` is used. Received env_id={env_id!r}"
            )
        if not bare and model_id is not None:
            folder = _renamed_copy(folder, source, model_id, Path(tmp) / "renamed")
        card = _verify(folder, source, bare=bare)
        new_id = card["id"]
        clashes = [e for e in find_models() if e.id == new_id]
        if clashes and not force:
            where = ", ".join(f"{e.source} {str(e.path)!r}" for e in clashes)
            raise FileExistsError(
                f"Model id `{new_id}` is already installed ({where}); pass `force=True` "
                f"to replace it"
            )
        _check_foreign_id(new_id)
        dest = user_models_dir() / new_id
        if dest.exists() and not force and all(e.path != dest for e in clashes):
            raise FileExistsError(
                f"{str(dest)!r} already exists; pass `force=True` to replace it"
            )
        with atomic_dir(dest, force=True) as out:
            _copy_model(folder, out)
            _check_copy(out, card, source)
        for e in clashes:  # a forced install replaces user models under other names
            if e.source == "user" and e.path != dest:
                shutil.rmtree(e.path)
    _changed()  # registration registers the new id
    entry = _read_entry(dest, "user")
    assert entry is not None
    return entry


def _staged(source: Path, staging: Path, env_id: str | None,
            model_id: str | None) -> tuple[Path, bool]:  # fmt: skip
    """The model folder ``source`` names (an archive extracted, a bare ``.onnx`` given a
    card, both in ``staging``), and whether ``source`` is a bare ``.onnx`` file."""
    lower = source.name.lower()
    if source.is_dir():
        return _model_root(source, source), False
    if lower.endswith(ARCHIVE_SUFFIXES):
        staging.mkdir()
        extract(source, staging)
        return _model_root(staging, source), False
    if lower.endswith(".onnx"):
        staging.mkdir()
        shutil.copyfile(source, staging / MODEL_FILENAME)
        card = _card_for_bare_onnx(staging / MODEL_FILENAME, env_id, model_id, source)
        text = json.dumps(card, indent=2) + "\n"
        (staging / CARD_FILENAME).write_text(text, encoding="utf-8")
        return staging, True
    raise ValueError(
        f"`source` should be a model folder, a .zip, .tar.gz or .onnx file. "
        f"Received {str(source)!r}"
    )


def _copy_model(folder: Path, out: Path) -> None:
    """Copy a model folder's files into ``out``; hidden entries and links to folders are
    left out, and a link to a file is copied as the file it names."""
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder)
        if rel.parts[0].startswith(".") or (path.is_symlink() and path.is_dir()):
            continue
        if path.is_dir():
            (out / rel).mkdir(parents=True, exist_ok=True)
        elif path.is_file():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, out / rel)


def _check_copy(out: Path, card: dict, source: Path) -> None:
    """Raise unless the staged copy holds the verified card and model (nothing half-made)."""
    try:
        copied = _parse_card(out, "user").card
    except (OSError, ValueError) as e:
        raise ValueError(f"The copy of `source` {str(source)!r} is unusable: {e}") from None
    if copied != card or sha256_file(out / MODEL_FILENAME) != card["sha256"]:
        raise ValueError(
            f"`source` {str(source)!r} changed while it was installed: the copied "
            f"{CARD_FILENAME} or {MODEL_FILENAME} differs from the verified one"
        )


def _renamed_copy(folder: Path, source: Path, model_id: str, dest: Path) -> Path:
    """A copy of model ``folder`` at ``dest`` whose card's ``id`` is ``model_id``."""
    _check_id(model_id, "`model_id`")
    card_path = folder / CARD_FILENAME
    if not card_path.is_file():
        raise FileNotFoundError(
            f"`source` {str(source)!r} should hold {CARD_FILENAME} next to {MODEL_FILENAME}"
        )
    shutil.copytree(folder, dest, symlinks=True, ignore=shutil.ignore_patterns(".*"))
    try:
        card = json.loads(card_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"{CARD_FILENAME} of {str(source)!r} is unreadable: {e}") from None
    if not isinstance(card, dict):
        raise ValueError(f"{CARD_FILENAME} of {str(source)!r} should hold a JSON object")
    card["id"] = model_id
    (dest / CARD_FILENAME).unlink()  # a symlinked card must not be written through
    (dest / CARD_FILENAME).write_text(json.dumps(card, indent=2) + "\n", encoding="utf-8")
    return dest


def _check_foreign_id(model_id: str) -> None:
    import gymnasium as gym

    spec = gym.registry.get(model_id)
    if spec is not None and spec.entry_point != "gym_drex.registration:make_registered_env":
        raise FileExistsError(
            f"Model id `{model_id}` is registered by another package ({spec.entry_point}); "
            f"choose another id"
        )


def remove(model_id: str) -> Path:
    """Delete a user-installed model and unregister its id; return the deleted folder.

    Bundled models are never deleted.

    Example:
        >>> remove("DREX-NoSuchThing-v0")
        Traceback (most recent call last):
        ...
        gym_drex.store.ModelNotFound: No model `DREX-NoSuchThing-v0` in the store...

    Raises:
        ModelNotFound: if no user model has this id.
        ValueError: if the id belongs to a bundled model only.
    """
    entry = get_model(model_id)
    if entry.source != "user":
        raise ValueError(
            f"`{model_id}` is bundled with gym-drex ({str(entry.path)!r}); only user models "
            f"can be removed"
        )
    shutil.rmtree(entry.path)
    _changed(entry.path)  # registration drops the id; a bundled one of that id comes back
    return entry.path
