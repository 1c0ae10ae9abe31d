"""After the stages: the learned reward as a self-describing ONNX graph.

The graph is written node by node from the trained weights instead of through
``torch.onnx.export``: an MLP is a handful of Gemm/Relu nodes, the result has no
dependency on which exporter a torch version defaults to, and normalisation, the
tanh, the ensemble mean and the output scale are all visible in the graph.
The gym-drex metadata (:data:`gym_drex._format.META_KEYS`) goes into
``metadata_props``; parity with torch is checked before anything is written.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper

from gym_drex._format import FORMAT_VERSION, META_KEYS, atomic_write
from gym_drex.fit.preferences import SnippetBank
from gym_drex.fit.reward_net import RewardEnsemble

__all__ = ["export_reward", "to_onnx", "check_parity", "save_onnx", "OPSET"]

OPSET = 17
IR_VERSION = 8  # readable by onnxruntime >= 1.14


def export_reward(
    reward: RewardEnsemble, bank: SnippetBank, metadata: dict[str, Any]
) -> tuple[onnx.ModelProto, float]:
    """The fit's export: ``reward`` as ONNX with ``metadata``, checked against torch on
    about 20,000 values of the bank's steps (every k-th row); returns the graph and
    the largest difference seen.

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> from gym_drex.fit.rollouts import Rollout
        >>> bank = SnippetBank([Rollout(np.ones((6, 3), np.float32), np.zeros((5, 1)),
        ...                             np.zeros(5), 0.0, 5)])
        >>> proto, diff = export_reward(RewardEnsemble([RewardNet(3, hidden=(4,),
        ...                             output="tanh")]), bank, {})
        >>> diff < 1e-5
        True
    """
    proto = to_onnx(reward, metadata)
    every = max(1, bank.obs.size // 20000)
    obs = bank.obs.reshape(-1, bank.obs.shape[-1])[::every]
    act = None if bank.acts is None else bank.acts.reshape(-1, bank.acts.shape[-1])[::every]
    return proto, check_parity(reward, proto, obs, act)


def to_onnx(
    model: RewardEnsemble, metadata: dict[str, Any], *, scale: float = 1.0
) -> onnx.ModelProto:
    """Build the ONNX graph of ``model``: inputs ``obs`` (and ``act``), output ``reward``.

    Args:
        model: the trained reward.
        metadata: values for :data:`META_KEYS` (by short name); JSON-encoded if not str.
        scale: constant multiplied into the output.

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> m = RewardEnsemble([RewardNet(3, hidden=(4,), output="tanh")])
        >>> proto = to_onnx(m, {"env_id": "Pendulum-v1"})
        >>> [i.name for i in proto.graph.input], [o.name for o in proto.graph.output]
        (['obs'], ['reward'])
    """
    nets = list(model.nets)
    obs_dim, act_dim = nets[0].obs_dim, nets[0].act_dim
    nodes, inits = [], []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", obs_dim])]
    x = "obs"
    if act_dim:
        inputs.append(helper.make_tensor_value_info("act", TensorProto.FLOAT, ["batch", act_dim]))
        nodes.append(helper.make_node("Concat", ["obs", "act"], ["x"], axis=1))
        x = "x"
    outs = []
    for m, net in enumerate(nets):
        p = f"m{m}_"
        nodes.append(helper.make_node("Sub", [x, const(p + "mean", net.in_mean)], [p + "c"]))
        nodes.append(helper.make_node("Div", [p + "c", const(p + "std", net.in_std)], [p + "h0"]))
        h = p + "h0"
        linears = [mod for mod in net.net if isinstance(mod, torch.nn.Linear)]
        for k, lin in enumerate(linears):
            w = const(f"{p}w{k}", lin.weight.detach().numpy())
            b = const(f"{p}b{k}", lin.bias.detach().numpy())
            z = f"{p}z{k}"
            nodes.append(helper.make_node("Gemm", [h, w, b], [z], transB=1))
            if k < len(linears) - 1:
                nodes.append(helper.make_node("Relu", [z], [f"{p}h{k + 1}"]))
                h = f"{p}h{k + 1}"
            else:
                h = z
        if net.output == "tanh":
            nodes.append(helper.make_node("Tanh", [h], [p + "out"]))
            h = p + "out"
        outs.append(h)
    mean_out = outs[0]
    if len(outs) > 1:
        nodes.append(helper.make_node("Mean", outs, ["ens"]))
        mean_out = "ens"
    nodes.append(helper.make_node("Add", [mean_out, const("offset", model.offset)], ["shifted"]))
    nodes.append(helper.make_node("Mul", ["shifted", const("scale", np.array(scale))], ["scaled"]))
    inits.append(numpy_helper.from_array(np.array([-1], np.int64), "flat_shape"))
    nodes.append(helper.make_node("Reshape", ["scaled", "flat_shape"], ["reward"]))
    graph = helper.make_graph(
        nodes,
        "gym_drex_reward",
        inputs,
        [helper.make_tensor_value_info("reward", TensorProto.FLOAT, ["batch"])],
        initializer=inits,
    )
    proto = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="gym-drex",
        ir_version=IR_VERSION,
    )
    meta = {"format_version": str(FORMAT_VERSION), **metadata}
    for short, value in meta.items():
        if short not in META_KEYS:
            raise KeyError(f"`metadata` key {short!r} is not one of {sorted(META_KEYS)}")
        text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        proto.metadata_props.append(onnx.StringStringEntryProto(key=META_KEYS[short], value=text))
    onnx.checker.check_model(proto)
    return proto


def check_parity(
    model: RewardEnsemble, proto: onnx.ModelProto, obs: np.ndarray, act: np.ndarray | None = None,
    *, scale: float = 1.0, atol: float = 1e-5, rtol: float = 1e-5,
) -> float:  # fmt: skip
    """Max abs difference between torch and onnxruntime on a batch; raises above
    ``atol + rtol * max |torch's rewards|``: float32 rounding grows with the size of
    the sums inside the net, which an unbounded linear-output net can make large, and
    shows on every row, small rewards included.

    Example:
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> m = RewardEnsemble([RewardNet(3, hidden=(4,), output="tanh")])
        >>> check_parity(m, to_onnx(m, {}), np.ones((5, 3), np.float32)) < 1e-5
        True

    Raises:
        RuntimeError: when the two disagree by more than that.
    """
    import onnxruntime as ort

    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    feed = {"obs": np.asarray(obs, np.float32)}
    if act is not None:
        feed["act"] = np.asarray(act, np.float32)
    got = sess.run(["reward"], feed)[0]
    with torch.no_grad():
        a = None if act is None else torch.as_tensor(feed["act"])
        want = (model(torch.as_tensor(feed["obs"]), a) * scale).numpy()
    if not len(want):
        return 0.0
    diff = float(np.max(np.abs(got - want)))
    size = float(np.max(np.abs(want)))
    if not diff <= atol + rtol * size:  # NaN counts as a difference
        raise RuntimeError(
            f"ONNX export differs from torch by {diff:.3g} (> {atol} + {rtol} x the largest "
            f"reward, {size:.6g})"
        )
    return diff


def save_onnx(proto: onnx.ModelProto, path: str | Path) -> str:
    """Write ``proto`` atomically and return its sha256.

    Example:
        >>> import tempfile, pathlib
        >>> from gym_drex.fit.reward_net import RewardNet
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "model.onnx"
        >>> net = RewardEnsemble([RewardNet(2, hidden=(3,), output="tanh")])
        >>> len(save_onnx(to_onnx(net, {}), p))
        64
    """
    data = proto.SerializeToString()
    with atomic_write(path, "wb") as f:
        f.write(data)
    return hashlib.sha256(data).hexdigest()
