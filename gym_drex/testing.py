"""Tiny ONNX reward models for tests, doctests and benchmarks.

These build models with the ``onnx`` helper API (``pip install gym-drex[train]``
brings ``onnx``); the runtime itself never needs it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from gym_drex._format import (
    CARD_FILENAME,
    FORMAT_VERSION,
    META_KEYS,
    MODEL_FILENAME,
    dumps_json,
    sha256_file,
    space_to_json,
)

__all__ = ["make_linear_model", "make_mlp_model", "write_model_folder"]

_OPSET = 17
_IR_VERSION = 8


def _onnx():
    try:
        import onnx
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "Building test models needs the `onnx` package: pip install 'gym-drex[train]'"
        ) from e
    return onnx


def _metadata(
    *,
    model_id: str | None,
    env_id: str | None,
    obs_space: spaces.Space | dict | None,
    act_space: spaces.Space | dict | None,
    obs_dim: int,
    act_dim: int,
    uses_action: bool,
    format_version: Any,
    env_kwargs: dict | None,
) -> dict[str, str]:
    def as_json(s: spaces.Space | dict | None, dim: int) -> dict:
        if s is None:
            return {"type": "Box", "shape": [dim], "dtype": "float32"}
        return s if isinstance(s, dict) else space_to_json(s)

    meta = {
        "format_version": str(format_version),
        "obs_space": dumps_json(as_json(obs_space, obs_dim)),
        "act_space": dumps_json(as_json(act_space, max(act_dim, 1))),
        "obs_dim": str(obs_dim),
        "act_dim": str(act_dim if uses_action else 0),
        "uses_action": "true" if uses_action else "false",
        "reward_convention": "next_obs",
        "env_kwargs": dumps_json(env_kwargs or {}),
        "gym_drex_version": "0.1.0",
    }
    if model_id is not None:
        meta["id"] = model_id
    if env_id is not None:
        meta["env_id"] = env_id
    return {META_KEYS[k]: v for k, v in meta.items()}


def _save(onnx, graph, path: Path, metadata: dict[str, str] | None) -> Path:
    model = onnx.helper.make_model(
        graph, opset_imports=[onnx.helper.make_opsetid("", _OPSET)], producer_name="gym_drex"
    )
    model.ir_version = _IR_VERSION
    if metadata:
        onnx.helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(model.SerializeToString())
    return path


def make_linear_model(
    path: str | os.PathLike,
    *,
    env_id: str | None = "HalfCheetah-v5",
    obs_dim: int = 17,
    act_dim: int = 0,
    weights: np.ndarray | None = None,
    bias: float = 0.0,
    tanh: bool = True,
    model_id: str | None = None,
    obs_space: spaces.Space | dict | None = None,
    act_space: spaces.Space | dict | None = None,
    env_kwargs: dict | None = None,
    format_version: Any = FORMAT_VERSION,
    metadata: bool = True,
    input_names: tuple[str, str] = ("obs", "act"),
    batch_output: bool = True,
) -> Path:
    """Write ``reward = tanh(w . [obs, act] + b)`` as an ONNX file with gym-drex metadata.

    Args:
        path: where to write the ``.onnx`` file.
        env_id: the base env recorded in the metadata (None leaves it out).
        obs_dim: size of the flattened observation.
        act_dim: size of the action input; 0 for a model that ignores actions.
        weights: ``obs_dim + act_dim`` weights; default ``linspace(-1, 1)``.
        bias: the bias ``b`` (``nan`` or ``inf`` make a broken model).
        tanh: squash the output with tanh.
        model_id: the ``DREX-*`` id; default ``DREX-<env name>-v0``.
        obs_space, act_space: spaces to record; default Box of the given sizes.
        env_kwargs: kwargs for the base env to record.
        format_version: the metadata format version to record.
        metadata: False writes no gym-drex metadata at all.
        input_names: graph input names.
        batch_output: False makes the output ``[batch, 1]`` instead of ``[batch]``.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.reward_model import RewardModel
        >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3,
        ...                       weights=np.array([1.0, 0.0, 0.0]), tanh=False)
        >>> RewardModel.load(p)(np.array([[2.0, 5.0, 5.0]], dtype=np.float32))
        array([2.], dtype=float32)
    """
    onnx = _onnx()
    from onnx import TensorProto, helper, numpy_helper

    n_in = obs_dim + act_dim
    w = np.linspace(-1.0, 1.0, n_in) if weights is None else np.asarray(weights, np.float64)
    if w.shape != (n_in,):
        raise ValueError(f"`weights` should have shape ({n_in},). Received {w.shape}")
    inits = [
        numpy_helper.from_array(w.reshape(n_in, 1).astype(np.float32), "W"),
        numpy_helper.from_array(np.array([bias], np.float32), "B"),
        numpy_helper.from_array(np.array([-1] if batch_output else [-1, 1], np.int64), "S"),
    ]
    inputs = [helper.make_tensor_value_info(input_names[0], TensorProto.FLOAT, ["N", obs_dim])]
    x = input_names[0]
    nodes = []
    if act_dim:
        inputs.append(
            helper.make_tensor_value_info(input_names[1], TensorProto.FLOAT, ["N", act_dim])
        )
        nodes.append(helper.make_node("Concat", [x, input_names[1]], ["x"], axis=1))
        x = "x"
    nodes += [
        helper.make_node("MatMul", [x, "W"], ["h"]),
        helper.make_node("Add", ["h", "B"], ["z"]),
        helper.make_node("Reshape", ["z", "S"], ["r" if tanh else "reward"]),
    ]
    if tanh:
        nodes.append(helper.make_node("Tanh", ["r"], ["reward"]))
    out_shape = ["N"] if batch_output else ["N", 1]
    graph = helper.make_graph(
        nodes,
        "linear_reward",
        inputs,
        [helper.make_tensor_value_info("reward", TensorProto.FLOAT, out_shape)],
        initializer=inits,
    )
    meta = None
    if metadata:
        name = (env_id or "Model").split(":")[-1].split("-v")[0]
        meta = _metadata(
            model_id=model_id or f"DREX-{name}-v0",
            env_id=env_id,
            obs_space=obs_space,
            act_space=act_space,
            obs_dim=obs_dim,
            act_dim=act_dim,
            uses_action=act_dim > 0,
            format_version=format_version,
            env_kwargs=env_kwargs,
        )
    return _save(onnx, graph, Path(path), meta)


def make_mlp_model(
    path: str | os.PathLike,
    *,
    env_id: str = "HalfCheetah-v5",
    obs_dim: int = 17,
    hidden: tuple[int, ...] = (256, 256),
    seed: int = 0,
    model_id: str | None = None,
) -> Path:
    """Write a realistic reward net: input normalisation, tanh MLP, tanh output.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.reward_model import RewardModel
        >>> m = RewardModel.load(make_mlp_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx"))
        >>> m(np.zeros((4, 17), np.float32)).shape
        (4,)
    """
    onnx = _onnx()
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(seed)
    inits = [
        numpy_helper.from_array(np.zeros(obs_dim, np.float32), "mean"),
        numpy_helper.from_array(np.ones(obs_dim, np.float32), "inv_std"),
    ]
    nodes = [
        helper.make_node("Sub", ["obs", "mean"], ["c"]),
        helper.make_node("Mul", ["c", "inv_std"], ["h0"]),
    ]
    sizes = (obs_dim, *hidden, 1)
    for i in range(len(sizes) - 1):
        w = rng.normal(0, 1 / np.sqrt(sizes[i]), (sizes[i], sizes[i + 1])).astype(np.float32)
        inits += [
            numpy_helper.from_array(w, f"W{i}"),
            numpy_helper.from_array(np.zeros(sizes[i + 1], np.float32), f"B{i}"),
        ]
        nodes += [
            helper.make_node("Gemm", [f"h{i}", f"W{i}", f"B{i}"], [f"g{i}"]),
            helper.make_node("Tanh", [f"g{i}"], [f"h{i + 1}"]),
        ]
    last = f"h{len(sizes) - 1}"
    inits.append(numpy_helper.from_array(np.array([-1], np.int64), "S"))
    nodes.append(helper.make_node("Reshape", [last, "S"], ["reward"]))
    graph = helper.make_graph(
        nodes,
        "mlp_reward",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_dim])],
        [helper.make_tensor_value_info("reward", TensorProto.FLOAT, ["N"])],
        initializer=inits,
    )
    name = env_id.split(":")[-1].split("-v")[0]
    meta = _metadata(
        model_id=model_id or f"DREX-{name}-v0",
        env_id=env_id,
        obs_space=None,
        act_space=None,
        obs_dim=obs_dim,
        act_dim=0,
        uses_action=False,
        format_version=FORMAT_VERSION,
        env_kwargs=None,
    )
    return _save(onnx, graph, Path(path), meta)


def write_model_folder(
    folder: str | os.PathLike,
    *,
    model_id: str = "DREX-HalfCheetah-v0",
    env_id: str = "HalfCheetah-v5",
    obs_dim: int = 17,
    act_dim: int = 0,
    env_kwargs: dict | None = None,
    metrics: dict | None = None,
    **model_kwargs: Any,
) -> Path:
    """Write a model folder (``model.onnx`` + ``card.json``) as the fit side exports it.

    Extra keyword arguments go to :func:`make_linear_model`.

    Example:
        >>> import tempfile, pathlib, json
        >>> d = write_model_folder(pathlib.Path(tempfile.mkdtemp()) / "cheetah")
        >>> json.loads((d / "card.json").read_text())["id"]
        'DREX-HalfCheetah-v0'
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    onnx_path = make_linear_model(
        folder / MODEL_FILENAME,
        env_id=env_id,
        obs_dim=obs_dim,
        act_dim=act_dim,
        model_id=model_id,
        env_kwargs=env_kwargs,
        **model_kwargs,
    )
    card = {
        "schema_version": FORMAT_VERSION,
        "id": model_id,
        "env_id": env_id,
        "env_kwargs": env_kwargs or {},
        "obs_space": {"type": "Box", "shape": [obs_dim], "dtype": "float32"},
        "act_space": {"type": "Box", "shape": [max(act_dim, 1)], "dtype": "float32"},
        "uses_action": act_dim > 0,
        "fit_config": {"preset": "test"},
        "seed": 0,
        "metrics": metrics
        if metrics is not None
        else {"pair_accuracy": 0.9, "pearson": 0.8, "spearman": 0.75, "demo_returns": [1.0]},
        "sha256": sha256_file(onnx_path),
        "gym_drex_version": "0.1.0",
    }
    (folder / CARD_FILENAME).write_text(json.dumps(card, indent=2) + "\n", encoding="utf-8")
    return folder
