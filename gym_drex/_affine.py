"""A numpy evaluator for reward graphs that are affine maps with tanh outputs.

The improved preset's reward net (every bundled model has one) is
input normalisation, a linear layer, a tanh and an output shift/scale. For such a
small graph most of an onnxruntime call is its fixed per-call cost (about 5-10 us,
more between two MuJoCo steps than in a tight loop), which is 10-20% of a MuJoCo
step. This module folds the whole graph into ``r = t + sum_j u_j * g_j(x . a_j +
c_j)`` (``g_j`` tanh or the identity, ``x`` the concatenated flat observation and
action) and evaluates that with one ``numpy.dot``: about 1 us.

It reads the ``.onnx`` file itself: the ONNX format is protocol buffers, and the few
fields needed (nodes, their attributes, initializers) are decoded here from the wire
format, so the runtime needs neither the ``onnx`` package nor torch. Anything it does
not understand (an unknown op, a hidden layer, external or sparse tensors, a
broadcast it cannot prove) makes :func:`compile_affine` return None, and the caller
uses onnxruntime. :class:`~gym_drex.reward_model.RewardModel` also checks the folded
map against onnxruntime on a probe batch before using it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["AffineTanh", "compile_affine", "read_graph"]


class _Unsupported(Exception):
    """The graph is outside what this module folds."""


# ------------------------------------------------------------------ protobuf wire format
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        if i >= len(buf):
            raise _Unsupported("truncated varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise _Unsupported("varint too long")


def _fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """``(field number, wire type, value)`` of one message; LEN values are bytes."""
    out, i, n = [], 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 2:
            size, i = _varint(buf, i)
            value, i = buf[i : i + size], i + size
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise _Unsupported(f"wire type {wire}")
        if i > n:
            raise _Unsupported("truncated message")
        out.append((field, wire, value))
    return out


def _signed(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def _packed_varints(wire: int, value: Any) -> list[int]:
    if wire == 0:
        return [_signed(value)]
    out, i = [], 0
    while i < len(value):
        v, i = _varint(value, i)
        out.append(_signed(v))
    return out


# ONNX TensorProto.DataType -> (numpy dtype, the typed repeated field that may hold it)
_DTYPES = {1: (np.float32, 4), 11: (np.float64, 10), 7: (np.int64, 7)}


def _tensor(buf: bytes) -> tuple[str, np.ndarray]:
    dims: list[int] = []
    name, dtype_code, raw, typed = "", None, None, []
    for field, wire, value in _fields(buf):
        if field == 1:
            dims += _packed_varints(wire, value)
        elif field == 2:
            dtype_code = value
        elif field == 8:
            name = value.decode("utf-8")
        elif field == 9:
            raw = value
        elif field in (4, 10, 7):
            typed.append((field, wire, value))
        elif field in (3, 13, 14):  # segment, external data, data location
            if field != 14 or value != 0:
                raise _Unsupported("segmented or external tensor")
    if dtype_code not in _DTYPES:
        raise _Unsupported(f"tensor data type {dtype_code}")
    dtype, typed_field = _DTYPES[dtype_code]
    count = int(np.prod(dims)) if dims else 1
    if raw is not None:
        arr = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"))
    else:
        values: list = []
        for field, wire, value in typed:
            if field != typed_field:
                raise _Unsupported("tensor data in the wrong field")
            if field == 7:
                values += _packed_varints(wire, value)
            elif wire not in ((2, 5) if field == 4 else (2, 1)):  # packed, or one value
                raise _Unsupported(f"tensor field {field} with wire type {wire}")
            else:
                values += [x[0] for x in struct.iter_unpack("<f" if field == 4 else "<d", value)]
        arr = np.asarray(values, dtype=dtype)
    if arr.size != count:
        raise _Unsupported("tensor size does not match its dims")
    return name, np.array(arr, dtype=np.float64 if dtype != np.int64 else np.int64).reshape(dims)


@dataclass
class _Node:
    op: str
    inputs: list[str]
    outputs: list[str]
    attrs: dict[str, Any]


def _attribute(buf: bytes) -> tuple[str, Any]:
    name, value = "", None
    for field, wire, v in _fields(buf):
        if field == 1:
            name = v.decode("utf-8")
        elif field == 2 and wire == 5:
            value = struct.unpack("<f", v)[0]
        elif field == 3:
            value = _signed(v)
        elif field == 8:
            value = (value or []) + _packed_varints(wire, v)
        elif field in (4, 5, 6, 7, 9, 10, 11, 21, 22, 23):  # strings, tensors, graphs...
            raise _Unsupported(f"attribute {name or '?'} of an unsupported kind")
    return name, value


def read_graph(data: bytes) -> tuple[list[_Node], dict[str, np.ndarray]]:
    """The nodes and initializers of a serialized ONNX ``ModelProto``.

    Raises ``ValueError`` for anything it cannot read (which the caller treats as "use
    onnxruntime"): nested subgraphs, sparse, external or non-numeric tensors.

    Example:
        >>> import pathlib, tempfile
        >>> from gym_drex.testing import make_linear_model
        >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3)
        >>> nodes, inits = read_graph(p.read_bytes())
        >>> [n.op for n in nodes], inits["W"].shape
        (['MatMul', 'Add', 'Reshape', 'Tanh'], (3, 1))
    """
    try:
        graph = [v for f, w, v in _fields(data) if f == 7 and w == 2]
        if len(graph) != 1:
            raise _Unsupported("no single graph")
        nodes, inits = [], {}
        for field, wire, value in _fields(graph[0]):
            if field in (1, 5, 15) and wire != 2:
                raise _Unsupported(f"graph field {field} is not a message")
            if field == 1:
                node = _Node("", [], [], {})
                for f, _w, v in _fields(value):
                    if f == 1:
                        node.inputs.append(v.decode("utf-8"))
                    elif f == 2:
                        node.outputs.append(v.decode("utf-8"))
                    elif f == 4:
                        node.op = v.decode("utf-8")
                    elif f == 5:
                        k, a = _attribute(v)
                        node.attrs[k] = a
                    elif f == 7 and v not in (b"", b"ai.onnx"):
                        raise _Unsupported(f"operator domain {v!r}")
                nodes.append(node)
            elif field == 5:
                name, arr = _tensor(value)
                inits[name] = arr
            elif field == 15:
                raise _Unsupported("sparse initializer")
        return nodes, inits
    except (
        _Unsupported,
        UnicodeDecodeError,
        struct.error,
        IndexError,
        ValueError,
        TypeError,
        AttributeError,
    ) as e:  # a malformed file, in whatever field
        raise ValueError(f"cannot fold this ONNX graph: {e}") from None


# ----------------------------------------------------------------------------- folding
@dataclass
class _Lin:
    """``g(x @ A + c) @ U + t`` for a batch ``x`` of shape (N, D): the value of one tensor.

    ``A`` is (D, J), ``c`` (J,), ``g`` a bool mask (J,) (tanh where True), ``U`` (J, K),
    ``t`` (K,). ``flat`` marks a tensor of shape (N,) (only when K == 1). A plain
    affine tensor has identity terms and ``U = I``.
    """

    A: np.ndarray
    c: np.ndarray
    g: np.ndarray
    U: np.ndarray
    t: np.ndarray
    flat: bool = False

    @property
    def width(self) -> int:
        return self.U.shape[1]

    def is_affine(self) -> bool:
        return not self.g.any()

    def collapsed(self) -> _Lin:
        """The same value with its identity terms merged into one affine map."""
        if not self.is_affine():
            raise _Unsupported("tanh of a value that already has a tanh")
        A, c = self.A @ self.U, self.c @ self.U + self.t
        k = A.shape[1]
        return _Lin(A, c, np.zeros(k, bool), np.eye(k), np.zeros(k), self.flat)


def _row(value: np.ndarray, width: int, flat: bool) -> np.ndarray:
    """A constant that broadcasts along the batch: as a (width,) row, or raise."""
    v = np.asarray(value, np.float64)
    if v.ndim == 0 or v.shape == (1,) or (v.shape == (1, 1) and not flat):
        return np.full(width, float(v.reshape(-1)[0]))
    if not flat and (v.shape == (width,) or v.shape == (1, width)):
        return v.reshape(width)
    raise _Unsupported(f"constant of shape {v.shape} against a value of width {width}")


def _affine_op(lin: _Lin, W: np.ndarray, b: np.ndarray) -> _Lin:
    """``value @ W + b``: a linear map of the output, so U and t absorb it."""
    return _Lin(lin.A, lin.c, lin.g, lin.U @ W, lin.t @ W + b, lin.flat)


def _scale(lin: _Lin, s: np.ndarray) -> _Lin:
    return _Lin(lin.A, lin.c, lin.g, lin.U * s, lin.t * s, lin.flat)


def _shift(lin: _Lin, b: np.ndarray) -> _Lin:
    return _Lin(lin.A, lin.c, lin.g, lin.U, lin.t + b, lin.flat)


def _sum(parts: list[_Lin], weight: float) -> _Lin:
    k, flat = parts[0].width, parts[0].flat
    if any(p.width != k or p.flat != flat for p in parts):
        raise _Unsupported("adding values of different shapes")
    return _Lin(
        np.concatenate([p.A for p in parts], axis=1),
        np.concatenate([p.c for p in parts]),
        np.concatenate([p.g for p in parts]),
        np.concatenate([p.U for p in parts], axis=0) * weight,
        sum(p.t for p in parts) * weight,
        flat,
    )


_CONST_OPS = {
    "Add": np.add, "Sub": np.subtract, "Mul": np.multiply, "Div": np.divide,
    "Tanh": np.tanh, "Identity": lambda x: x,
}  # fmt: skip


def _step(node: _Node, vals: dict[str, Any]) -> Any:
    op, ins = node.op, [vals.get(name) for name in node.inputs if name != ""]
    if any(v is None for v in ins):
        raise _Unsupported(f"{op} reads a tensor that is neither an input nor folded")
    syms = [v for v in ins if isinstance(v, _Lin)]
    if not syms:  # constant folding
        if op == "Reshape":
            return np.reshape(ins[0], [int(d) for d in ins[1]])
        if op in _CONST_OPS:
            return _CONST_OPS[op](*ins)
        raise _Unsupported(f"constant {op}")
    if op == "Identity":
        return ins[0]
    if op in ("Add", "Sub"):
        a, b = ins
        if isinstance(a, _Lin) and isinstance(b, _Lin):
            return _sum([a, b if op == "Add" else _scale(b, -np.ones(b.width))], 1.0)
        if isinstance(a, _Lin):
            bb = _row(b, a.width, a.flat)
            return _shift(a, bb if op == "Add" else -bb)
        ba = _row(a, b.width, b.flat)
        return _shift(b, ba) if op == "Add" else _shift(_scale(b, -np.ones(b.width)), ba)
    if op in ("Mul", "Div"):
        a, b = ins
        if isinstance(b, _Lin) and op == "Mul":
            a, b = b, a
        if isinstance(b, _Lin) or not isinstance(a, _Lin):
            raise _Unsupported(f"{op} of two non-constant values")
        s = _row(b, a.width, a.flat)
        return _scale(a, s if op == "Mul" else 1.0 / s)
    if op in ("Mean", "Sum"):
        if len(syms) != len(ins):
            raise _Unsupported(f"{op} with a constant")
        return _sum(syms, 1.0 / len(syms) if op == "Mean" else 1.0)
    if op == "Tanh":
        lin = ins[0].collapsed()
        return _Lin(lin.A, lin.c, np.ones(lin.width, bool), np.eye(lin.width),
                    np.zeros(lin.width), lin.flat)  # fmt: skip
    if op in ("Gemm", "MatMul"):
        a, W = ins[0], ins[1]
        if not isinstance(a, _Lin) or isinstance(W, _Lin) or a.flat:
            raise _Unsupported(f"{op} on this input")
        W = np.asarray(W, np.float64)
        at = node.attrs
        if op == "Gemm":
            if at.get("transA", 0):
                raise _Unsupported("Gemm transA")
            W = W.T if at.get("transB", 0) else W
            W = W * float(at.get("alpha", 1.0))
        if W.ndim != 2 or W.shape[0] != a.width:
            raise _Unsupported(f"{op} weight of shape {W.shape} on width {a.width}")
        b = np.zeros(W.shape[1])
        if op == "Gemm" and len(ins) > 2:
            if isinstance(ins[2], _Lin):
                raise _Unsupported("Gemm with a non-constant C")
            b = _row(ins[2], W.shape[1], False) * float(at.get("beta", 1.0))
        return _affine_op(a, W, b)
    if op == "Reshape":
        a, shape = ins
        if isinstance(shape, _Lin):
            raise _Unsupported("Reshape to a computed shape")
        shape = [int(d) for d in np.asarray(shape).reshape(-1)]
        if a.width == 1 and shape == [-1]:
            return _Lin(a.A, a.c, a.g, a.U, a.t, True)
        if a.width == 1 and shape in ([-1, 1], [0, 1], [0, -1]):
            return _Lin(a.A, a.c, a.g, a.U, a.t, False)
        raise _Unsupported(f"Reshape of width {a.width} to {shape}")
    if op == "Concat":
        raise _Unsupported("Concat other than of the graph inputs")
    raise _Unsupported(f"operator {op}")


class AffineTanh:
    """``r = t + sum_j u_j * g_j(obs . a_j + act . b_j + c_j)``, evaluated with numpy.

    Built by :func:`compile_affine`. ``one`` returns a Python float for one transition;
    ``batch`` a float32 array for ``(N, obs_dim)`` rows. Computed in float64 (the
    onnxruntime graph computes in float32; the two agree to about 1e-6).

    Attributes:
        terms: the number of terms ``j`` (1 for a single linear net with a tanh).
        bounded: whether every term has a tanh and ``sum_j |u_j| + |t| < 1e38``, so a
            reward is finite unless an input is NaN (or infinite where a weight is 0).

    Example:
        >>> f = AffineTanh(np.array([[1.0], [2.0]]), np.array([0.0]), np.array([True]),
        ...                np.array([1.0]), 1.0, obs_dim=2)
        >>> round(f.one(np.array([0.5, 0.0])), 6) == round(1 + math.tanh(0.5), 6)
        True
        >>> f.batch(np.zeros((3, 2))).tolist()
        [1.0, 1.0, 1.0]
    """

    def __init__(self, A: np.ndarray, c: np.ndarray, g: np.ndarray, u: np.ndarray, t: float,
                 obs_dim: int) -> None:  # fmt: skip
        # Merge the identity terms: sum_j u_j (x . a_j + c_j) is one affine term.
        ident = ~g
        if ident.sum() > 1 or (ident.any() and g.any()):
            lin_a = A[:, ident] @ u[ident]
            t = t + float(c[ident] @ u[ident])
            A, c, u, g = A[:, g], c[g], u[g], g[g]
            A = np.concatenate([A, lin_a[:, None]], axis=1)
            c, u, g = np.append(c, 0.0), np.append(u, 1.0), np.append(g, False)
        self.terms = len(c)
        self._obs_w = np.ascontiguousarray(A[:obs_dim])
        self._act_w = np.ascontiguousarray(A[obs_dim:]) if A.shape[0] > obs_dim else None
        self._c, self._g, self._u, self._t = c, g, u, float(t)
        self.bounded = bool(g.all()) and float(np.abs(u).sum()) + abs(self._t) < 1e38
        if self.terms == 1:  # the common case: plain floats, math.tanh
            self._w1 = self._obs_w[:, 0].copy()
            self._a1 = None if self._act_w is None else self._act_w[:, 0].copy()
            self._c1, self._u1 = float(c[0]), float(u[0])
            self._tanh1 = bool(g[0])

    def one(self, obs: Any, act: Any = None) -> float | None:
        """The reward of one flat observation (and action); None for a shape it cannot
        take, so the caller can raise its own error.

        Example:
            >>> import pathlib, tempfile
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       weights=np.array([1.0, 2.0]), tanh=False)
            >>> compile_affine(p.read_bytes(), "obs", None, 2, 0).one(np.array([1.0, 1.0]))
            3.0
        """
        try:
            if self.terms == 1:
                z = np.dot(obs, self._w1)
                if self._a1 is not None:
                    z = z + np.dot(act, self._a1)
                if z.__class__ is not np.float64:  # a 2-D obs, or another dtype
                    return None
                z = float(z) + self._c1
                return self._t + self._u1 * (math.tanh(z) if self._tanh1 else z)
            z = np.dot(obs, self._obs_w)
            if self._act_w is not None:
                z = z + np.dot(act, self._act_w)
            if z.shape != (self.terms,):
                return None
            z = z + self._c
            return float(self._t + self._u @ np.where(self._g, np.tanh(z), z))
        except (ValueError, TypeError):
            return None

    def magnitude(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """Per row, the size of the sums behind each reward: ``sum_j |u_j| (|x| . |a_j|
        + |c_j|) + |t|``. A float32 evaluation of the graph may be off by about 1e-7
        of this; :class:`~gym_drex.reward_model.RewardModel` scales its check by it.

        Example:
            >>> import pathlib, tempfile
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       weights=np.array([1.0, -2.0]), tanh=False)
            >>> compile_affine(p.read_bytes(), "obs", None, 2, 0).magnitude(np.ones((1, 2)))
            array([3.])
        """
        z = np.abs(obs) @ np.abs(self._obs_w)
        if self._act_w is not None:
            z += np.abs(act) @ np.abs(self._act_w)
        return (z + np.abs(self._c)) @ np.abs(self._u) + abs(self._t)

    def batch(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """Rewards of ``(N, obs_dim)`` rows (and ``(N, act_dim)`` actions), float32.

        Example:
            >>> import pathlib, tempfile
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       weights=np.array([1.0, 2.0]), tanh=False)
            >>> compile_affine(p.read_bytes(), "obs", None, 2, 0).batch(np.ones((3, 2)))
            array([3., 3., 3.], dtype=float32)
        """
        out = self.values(obs, act)
        if self.bounded:  # tanh terms only: the cast cannot overflow
            return out.astype(np.float32)
        with np.errstate(over="ignore"):  # beyond float32's range: inf, as onnxruntime's
            return out.astype(np.float32)

    def agrees(self, obs: np.ndarray, act: np.ndarray | None, want: np.ndarray) -> bool:
        """Whether this form gives the rewards ``want`` (onnxruntime's) on ``obs`` (and
        ``act``), through both :meth:`batch` and :meth:`one` (on the first four rows).

        onnxruntime sums in float32, so the tolerance scales with the size of the terms
        summed (:meth:`magnitude`); NaN agrees with NaN.

        Example:
            >>> f = AffineTanh(np.array([[1.0]]), np.array([0.0]), np.array([False]),
            ...                np.array([1.0]), 0.0, obs_dim=1)
            >>> x = np.array([[1.0], [2.0]])
            >>> f.agrees(x, None, np.array([1.0, 2.0])), f.agrees(x, None, np.array([1.0, 3.0]))
            (True, False)
        """
        got = self.batch(obs, act).astype(np.float64)
        if want.shape != got.shape:
            return False
        tol = 1e-5 * (1.0 + np.abs(want) + self.magnitude(obs, act))
        nan = np.isnan(got) & np.isnan(want)
        if not np.all((np.abs(got - want) <= tol) | nan):
            return False
        for i in range(min(4, len(obs))):
            v = self.one(obs[i].astype(np.float64), None if act is None else act[i])
            if v is None or not (abs(v - want[i]) <= tol[i] or (math.isnan(v) and nan[i])):
                return False
        return True

    def values(self, obs: np.ndarray, act: np.ndarray | None = None) -> np.ndarray:
        """The float64 rewards of ``(N, obs_dim)`` rows, as :meth:`one` computes them
        (:meth:`batch` rounds them to float32). A new array each call.

        Example:
            >>> import pathlib, tempfile
            >>> from gym_drex.testing import make_linear_model
            >>> p = make_linear_model(pathlib.Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=2,
            ...                       weights=np.array([0.1, 0.2]), tanh=False)
            >>> compile_affine(p.read_bytes(), "obs", None, 2, 0).values(np.ones((2, 2)))
            array([0.3, 0.3])
        """
        if self.terms == 1:
            out = np.dot(obs, self._w1)
            if self._a1 is not None:
                out += np.dot(act, self._a1)
            out += self._c1
            if self._tanh1:
                np.tanh(out, out=out)
            if self._u1 != 1.0:  # each ufunc call costs ~0.4 us; the exported scale is 1
                out *= self._u1
            out += self._t
        else:
            z = obs @ self._obs_w
            if self._act_w is not None:
                z += act @ self._act_w
            z += self._c
            if self._g.all():
                np.tanh(z, out=z)
            elif self._g.any():
                z[:, self._g] = np.tanh(z[:, self._g])
            out = z @ self._u
            out += self._t
        return out


def compile_affine(
    data: bytes, obs_name: str, act_name: str | None, obs_dim: int, act_dim: int,
    out_name: str = "reward",
) -> AffineTanh | None:  # fmt: skip
    """Fold a serialized ONNX reward graph into an :class:`AffineTanh`, or None.

    None means the graph is not an affine map with tanh outputs (a hidden layer, an
    unknown op) or cannot be read here; the caller then uses onnxruntime.

    Example:
        >>> import pathlib, tempfile
        >>> from gym_drex.testing import make_linear_model, make_mlp_model
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> compile_affine(make_linear_model(d / "a.onnx", obs_dim=3).read_bytes(),
        ...                "obs", None, 3, 0).terms
        1
        >>> compile_affine(make_mlp_model(d / "b.onnx").read_bytes(), "obs", None, 17, 0)
    """
    try:
        nodes, inits = read_graph(data)
    except ValueError:
        return None
    dim = obs_dim + act_dim
    eye = np.eye(dim)

    def var(cols: slice) -> _Lin:
        A = eye[:, cols]
        k = A.shape[1]
        return _Lin(A, np.zeros(k), np.zeros(k, bool), np.eye(k), np.zeros(k))

    vals: dict[str, Any] = dict(inits)
    vals[obs_name] = var(slice(0, obs_dim))
    if act_name is not None:
        vals[act_name] = var(slice(obs_dim, dim))
    try:
        for node in nodes:
            if len(node.outputs) != 1:
                raise _Unsupported(f"{node.op} with {len(node.outputs)} outputs")
            if node.op == "Concat":
                if node.inputs == [obs_name, act_name] and node.attrs.get("axis") in (1, -1):
                    vals[node.outputs[0]] = var(slice(0, dim))
                    continue
            vals[node.outputs[0]] = _step(node, vals)
        out = vals.get(out_name)
        if not isinstance(out, _Lin) or out.width != 1:
            return None
        return AffineTanh(out.A, out.c, out.g, out.U[:, 0], float(out.t[0]), obs_dim)
    except (_Unsupported, ValueError, FloatingPointError):
        return None
