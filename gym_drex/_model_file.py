"""Read a reward model file: its card, its ONNX graph's inputs and outputs, its metadata.

:class:`~gym_drex.reward_model.RewardModel` loads through :func:`describe`, which checks
the gym-drex ``metadata_props`` of :mod:`gym_drex._format` against the graph and returns
what the model needs to run: input and output names, sizes, spaces, id and env. A
``.onnx`` file without gym-drex metadata is accepted when its shapes look like a
reward model (with a warning: its observation space cannot be checked). Nothing here
imports torch.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

from gym_drex._format import CARD_FILENAME, FORMAT_VERSION, META_KEYS, MODEL_FILENAME, sha256_file

__all__ = ["locate", "read_card", "describe"]


def locate(path: Any) -> tuple[Path, Path, dict[str, Any] | None]:
    """The model at ``path``: the path, its ``.onnx`` file and its card (None for a bare
    ``.onnx`` file or a folder without ``card.json``).

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.testing import write_model_folder
        >>> folder = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "m")
        >>> path, onnx_path, card = locate(folder)
        >>> onnx_path.name, card["id"]
        ('model.onnx', 'DREX-HalfCheetah-v0')

    Raises:
        TypeError: if ``path`` is not a str or path.
        FileNotFoundError: if ``path`` or the folder's ``model.onnx`` is missing.
        ValueError: if the card is unreadable or its sha256 does not match.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(
            f"`path` should be a .onnx file or a model folder (str or path). "
            f"Received {type(path).__name__}"
        )
    path = Path(path).expanduser()
    if not path.exists():
        raise FileNotFoundError(
            f"`path` should be a .onnx file or a model folder. {str(path)!r} does not exist"
        )
    card = None
    if path.is_dir():
        onnx_path = path / MODEL_FILENAME
        if not onnx_path.is_file():
            found = sorted(p.name for p in path.iterdir())
            more = f" and {len(found) - 10} more" if len(found) > 10 else ""
            raise FileNotFoundError(
                f"Model folder {str(path)!r} should hold {MODEL_FILENAME}. "
                f"Found {found[:10]}{more}"
            )
        card = read_card(path / CARD_FILENAME, onnx_path)
    else:
        onnx_path = path
    return path, onnx_path, card


def read_card(card_path: Path, onnx_path: Path) -> dict[str, Any] | None:
    """A model folder's ``card.json`` as a dict (None when there is none), checked
    against the sha256 of ``onnx_path`` when the card records one.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.testing import write_model_folder
        >>> folder = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "m")
        >>> read_card(folder / "card.json", folder / "model.onnx")["id"]
        'DREX-HalfCheetah-v0'
        >>> read_card(folder / "no-card.json", folder / "model.onnx") is None
        True

    Raises:
        ValueError: if the card is not a JSON object or its sha256 does not match.
    """
    if not card_path.is_file():
        return None
    try:
        card = json.loads(card_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{str(card_path)!r} should be a JSON object. Cannot read it: {e}") from e
    if not isinstance(card, dict):
        raise ValueError(
            f"{str(card_path)!r} should be a JSON object. Received {type(card).__name__}"
        )
    want = card.get("sha256")
    if want:
        have = sha256_file(onnx_path)
        if have != want:
            raise ValueError(
                f"`sha256` in {str(card_path)!r} should match {onnx_path.name}. "
                f"Card says {want}, file has {have}"
            )
    return card


def _shape_str(shape: Any) -> str:
    return "[" + ", ".join(str(d) for d in shape) + "]"


def _static_dim(dim: Any) -> int | None:
    return dim if isinstance(dim, int) and dim > 0 else None


class _Graph:
    """The graph's inputs and outputs, the gym-drex metadata and how to name them in errors."""

    def __init__(self, session: Any, metadata: dict[str, str], onnx_path: Path) -> None:
        self.inputs = session.get_inputs()
        self.outputs = session.get_outputs()
        self.by_name = {i.name: i for i in self.inputs}
        self.metadata = metadata
        self.name = repr(str(onnx_path))
        self.found = (
            f"inputs {[(i.name, i.shape) for i in self.inputs]}, "
            f"outputs {[(o.name, o.shape) for o in self.outputs]}"
        )

    def json_meta(self, key: str) -> Any:
        value = self.metadata.get(META_KEYS[key])
        if value is None:
            return None
        try:
            return json.loads(value)
        except json.JSONDecodeError as e:
            raise ValueError(
                f"`{META_KEYS[key]}` in {self.name} should be JSON. Received {value!r}"
            ) from e

    def int_meta(self, key: str) -> int | None:
        value = self.metadata.get(META_KEYS[key])
        if value is None:
            return None
        try:
            return int(value)
        except ValueError:
            raise ValueError(
                f"`{META_KEYS[key]}` in {self.name} should be an integer. Received {value!r}"
            ) from None


def describe(session: Any, metadata: dict[str, str], onnx_path: Path) -> dict[str, Any]:
    """Input/output names, sizes, spaces, id and env of a model, from its graph and metadata.

    Args:
        session: the model's ``onnxruntime.InferenceSession``.
        metadata: its ``metadata_props`` whose keys start with ``gym_drex.``.
        onnx_path: the file, for messages.

    Returns:
        The keyword arguments of :class:`~gym_drex.reward_model.RewardModel` that
        describe the graph (``obs_name``, ``act_name``, ``out_name``, ``obs_dim``,
        ``act_dim``, ``obs_space``, ``act_space``, ``model_id``, ``env_id``,
        ``env_kwargs``).

    Example:
        >>> import tempfile, pathlib, onnxruntime as ort
        >>> from gym_drex.testing import make_linear_model
        >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
        >>> s = ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
        >>> meta = {k: v for k, v in s.get_modelmeta().custom_metadata_map.items()
        ...         if k.startswith("gym_drex.")}
        >>> d = describe(s, meta, p)
        >>> d["obs_dim"], d["act_name"], d["env_id"]
        (3, None, 'HalfCheetah-v5')

    Raises:
        ValueError: if the metadata has an unknown format version or contradicts the
            graph, or the graph does not look like a reward model.
    """
    g = _Graph(session, metadata, onnx_path)
    if not metadata:
        return _describe_bare(g)
    _check_version(g)
    obs_dim = _obs_dim(g)
    uses_action = _uses_action(g)
    act_dim = _act_dim(g) if uses_action else 0
    out_name = _out_name(g)
    env_kwargs = g.json_meta("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(
            f"`{META_KEYS['env_kwargs']}` in {g.name} should be a JSON object. "
            f"Received {env_kwargs!r}"
        )
    return {
        "obs_name": "obs",
        "act_name": "act" if uses_action else None,
        "out_name": out_name,
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "obs_space": g.json_meta("obs_space"),
        "act_space": g.json_meta("act_space") if uses_action else None,
        "model_id": metadata.get(META_KEYS["id"]),
        "env_id": metadata.get(META_KEYS["env_id"]),
        "env_kwargs": env_kwargs,
    }


def _check_version(g: _Graph) -> None:
    key = META_KEYS["format_version"]
    version = g.metadata.get(key)
    if version is None:
        raise ValueError(
            f"{g.name} has gym-drex metadata but no `{key}`; found keys {sorted(g.metadata)}"
        )
    if version != str(FORMAT_VERSION):
        newer = version.isdigit() and int(version) > FORMAT_VERSION
        advice = "; a newer gym-drex wrote it, upgrade gym-drex" if newer else ""
        raise ValueError(
            f"`{key}` in {g.name} should be {FORMAT_VERSION}, the format this gym-drex "
            f"reads. Received {version!r}{advice}"
        )


def _obs_dim(g: _Graph) -> int:
    if "obs" not in g.by_name:
        raise ValueError(f"{g.name} should have a graph input named 'obs'. Found {g.found}")
    shape = g.by_name["obs"].shape
    if len(shape) != 2:
        raise ValueError(
            f"Input 'obs' of {g.name} should have shape [batch, obs_dim]. "
            f"Received {_shape_str(shape)}"
        )
    graph_obs = _static_dim(shape[-1])
    obs_dim = g.int_meta("obs_dim")
    if obs_dim is None:
        obs_dim = graph_obs
    if obs_dim is None:
        raise ValueError(
            f"{g.name} gives no `{META_KEYS['obs_dim']}` and its 'obs' input is dynamic"
        )
    if graph_obs is not None and graph_obs != obs_dim:
        raise ValueError(
            f"`{META_KEYS['obs_dim']}` in {g.name} says {obs_dim}, but its 'obs' input has "
            f"shape {_shape_str(shape)}"
        )
    return obs_dim


def _uses_action(g: _Graph) -> bool:
    key = META_KEYS["uses_action"]
    raw = g.metadata.get(key, "true" if "act" in g.by_name else "false")
    if raw not in ("true", "false"):
        raise ValueError(f"`{key}` in {g.name} should be 'true' or 'false'. Received {raw!r}")
    if raw == "true" and "act" not in g.by_name:
        raise ValueError(
            f"{g.name} says it uses actions, so it should have a graph input named 'act'. "
            f"Found {g.found}"
        )
    return raw == "true"


def _act_dim(g: _Graph) -> int:
    key = META_KEYS["act_dim"]
    act_shape = g.by_name["act"].shape
    graph_act = _static_dim(act_shape[-1]) if len(act_shape) == 2 else None
    act_dim = g.int_meta("act_dim")
    act_dim = graph_act if act_dim is None else act_dim
    if act_dim is None or act_dim <= 0:
        raise ValueError(
            f"{g.name} uses actions, so `{key}` should be a positive integer. "
            f"Received {g.metadata.get(key)!r}"
        )
    if len(act_shape) != 2 or (graph_act is not None and graph_act != act_dim):
        raise ValueError(
            f"`{key}` in {g.name} says {act_dim}, but its 'act' input has "
            f"shape {_shape_str(act_shape)}"
        )
    return act_dim


def _out_name(g: _Graph) -> str:
    out_names = [o.name for o in g.outputs]
    if len(g.outputs) != 1 and "reward" not in out_names:
        raise ValueError(f"{g.name} should have an output named 'reward'. Found {g.found}")
    return "reward" if "reward" in out_names else out_names[0]


def _describe_bare(g: _Graph) -> dict[str, Any]:
    """An ONNX file without gym-drex metadata: accept it if its shapes fit."""
    inputs, outputs = g.inputs, g.outputs
    expected = (
        "one or two float inputs of shape [batch, dim] (obs[, act]) and one output of "
        "shape [batch] or [batch, 1]"
    )
    dims = [
        _static_dim(i.shape[1]) if len(i.shape) == 2 and i.type == "tensor(float)" else None
        for i in inputs
    ]
    out_ok = len(outputs) == 1 and (
        len(outputs[0].shape) == 1 or (len(outputs[0].shape) == 2 and outputs[0].shape[1] == 1)
    )
    if not (1 <= len(inputs) <= 2) or None in dims or not out_ok:
        raise ValueError(
            f"{g.name} has no gym-drex metadata, and its graph does not look like a reward "
            f"model: expected {expected}. Found {g.found}"
        )
    warnings.warn(
        f"{g.name} has no gym-drex metadata; loading it anyway from its input/output shapes "
        f"(obs_dim {dims[0]}{f', act_dim {dims[1]}' if len(dims) == 2 else ''}). Its "
        f"observation space cannot be checked beyond its size",
        UserWarning,
        stacklevel=4,  # _describe_bare < describe < RewardModel.load < its caller
    )
    return {
        "obs_name": inputs[0].name,
        "act_name": inputs[1].name if len(inputs) == 2 else None,
        "out_name": outputs[0].name,
        "obs_dim": dims[0],
        "act_dim": dims[1] if len(inputs) == 2 else 0,
        "obs_space": None,
        "act_space": None,
        "model_id": None,
        "env_id": None,
        "env_kwargs": {},
    }
