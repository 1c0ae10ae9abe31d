"""Tests of gym_drex/_affine.py: the folded numpy form of affine-tanh reward graphs,
and RewardModel's choice between it and onnxruntime."""

import pickle

import numpy as np
import onnxruntime as ort
import pytest

from gym_drex import _affine
from gym_drex._affine import compile_affine, read_graph
from gym_drex.reward_model import BACKEND_ENV, RewardModel
from gym_drex.store import bundled_models_dir
from gym_drex.testing import make_linear_model, make_mlp_model

torch = pytest.importorskip("torch")
from gym_drex.fit.export import save_onnx, to_onnx  # noqa: E402
from gym_drex.fit.reward_net import RewardEnsemble, RewardNet  # noqa: E402


def _ort(path, obs, act=None):
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feed = {"obs": obs.astype(np.float32)}
    if act is not None:
        feed["act"] = act.astype(np.float32)
    return sess.run(None, feed)[0].reshape(-1)


def _exported(tmp_path, *, members=1, act_dim=0, outputs=("tanh",), scale=1.0, seed=0):
    """A model the way `gym-drex fit` writes it: normalisation, linear nets, their
    mean, the offset and the output scale (``outputs`` cycles over the members)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    nets = []
    for m in range(members):
        d = 5 + act_dim
        nets.append(RewardNet(5, act_dim, hidden=(), output=outputs[m % len(outputs)],
                              mean=rng.normal(0, 2, d), std=rng.uniform(0.1, 3, d)))  # fmt: skip
    model = RewardEnsemble(nets, offset=float(rng.normal()))
    meta = {"obs_dim": 5, "act_dim": act_dim, "uses_action": "true" if act_dim else "false"}
    path = tmp_path / f"m{seed}.onnx"
    save_onnx(to_onnx(model, meta, scale=scale), path)
    return path


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"members": 3},
        {"members": 3, "outputs": ("tanh", "linear")},
        {"members": 2, "outputs": ("linear",)},
        {"act_dim": 2},
        {"members": 2, "act_dim": 3, "scale": -2.5},
    ],
)
def test_exported_graphs_fold_and_agree_with_onnxruntime(tmp_path, kw):
    path = _exported(tmp_path, **kw)
    act_dim = kw.get("act_dim", 0)
    fast = compile_affine(path.read_bytes(), "obs", "act" if act_dim else None, 5, act_dim)
    assert fast is not None
    rng = np.random.default_rng(1)
    obs = rng.normal(0, 3, (200, 5))
    act = rng.normal(0, 1, (200, act_dim)) if act_dim else None
    want = _ort(path, obs, act)
    np.testing.assert_allclose(fast.batch(obs, act), want, rtol=1e-5, atol=1e-5)
    values = fast.values(obs, act)  # float64: batch is these, rounded to float32
    assert values.dtype == np.float64
    np.testing.assert_array_equal(fast.batch(obs, act), values.astype(np.float32))
    for i in range(5):
        one = fast.one(obs[i], None if act is None else act[i])
        assert isinstance(one, float) and abs(one - want[i]) < 1e-5
        assert one == pytest.approx(values[i], rel=1e-12, abs=1e-12)
    assert fast.bounded is all(o == "tanh" for o in kw.get("outputs", ("tanh",)))
    # Identity terms are merged into one: a mixed ensemble has its tanh terms plus one.
    n_tanh = sum(o == "tanh" for o in
                 [kw.get("outputs", ("tanh",))[m % len(kw.get("outputs", ("tanh",)))]
                  for m in range(kw.get("members", 1))])  # fmt: skip
    assert fast.terms == n_tanh + (n_tanh < kw.get("members", 1))


@pytest.mark.parametrize("folder", ["halfcheetah", "hopper", "walker2d", "ant"])
def test_bundled_linear_models_use_numpy(folder):
    path = bundled_models_dir() / folder
    fast, slow = RewardModel.load(path), RewardModel.load(path, backend="onnxruntime")
    assert (fast.backend, slow.backend) == ("numpy", "onnxruntime")
    obs = np.random.default_rng(0).normal(0, 1, (64, fast.obs_dim))
    np.testing.assert_allclose(fast(obs), slow(obs), rtol=1e-5, atol=1e-4)
    assert abs(fast.reward_one(obs[0]) - slow.reward_one(obs[0])) < 1e-4


def test_the_vector_path_is_reward_one_in_float64(tmp_path):
    """RewardModel._rewards64, which the vector wrapper calls: on the numpy backend with
    bounded terms, float64 rewards equal to reward_one's; every other case is
    __call__'s float32 rewards, widened."""
    model = RewardModel.load(bundled_models_dir() / "halfcheetah")
    obs = np.random.default_rng(0).normal(0, 1, (8, 17))
    got = model._rewards64(obs, None)
    assert got.dtype == np.float64 and got is not model._rewards64(obs, None)
    np.testing.assert_allclose(got, [model.reward_one(o) for o in obs], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got, model(obs), rtol=1e-6)
    bad = obs.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"should return finite rewards. Received 1 "):
        model._rewards64(bad, None)
    others = [
        (RewardModel.load(bundled_models_dir() / "halfcheetah", backend="onnxruntime"), obs),
        (model, obs.astype(np.int64)),  # integer rows: __call__ casts them
        (RewardModel.load(make_linear_model(tmp_path / "lin.onnx", tanh=False)), obs),
    ]
    for other, rows in others:
        np.testing.assert_array_equal(other._rewards64(rows, None),
                                      other(rows).astype(np.float64))  # fmt: skip
    with pytest.raises(ValueError, match=r"`obs` should have shape \(N, 17\)"):
        model._rewards64(obs[:, :5], None)
    with_act = RewardModel.load(make_linear_model(tmp_path / "act.onnx", obs_dim=3, act_dim=2))
    o, a = np.ones((4, 3)), np.full((4, 2), 0.5)
    np.testing.assert_allclose(with_act._rewards64(o, a), [with_act.reward_one(o[0], a[0])] * 4,
                               rtol=1e-12)  # fmt: skip
    with pytest.raises(ValueError, match="`act` should be given"):
        with_act._rewards64(o, None)


def test_graphs_with_a_hidden_layer_stay_on_onnxruntime(tmp_path):
    mlp = make_mlp_model(tmp_path / "mlp.onnx", hidden=(8,))
    assert compile_affine(mlp.read_bytes(), "obs", None, 17, 0) is None
    assert RewardModel.load(mlp).backend == "onnxruntime"
    relu = tmp_path / "relu.onnx"
    net = RewardNet(4, hidden=(6,), output="tanh", mean=np.zeros(4), std=np.ones(4))
    save_onnx(to_onnx(RewardEnsemble([net]), {"obs_dim": 4}), relu)
    assert compile_affine(relu.read_bytes(), "obs", None, 4, 0) is None
    with pytest.raises(ValueError, match=r"`backend` 'numpy' cannot compute .*not an affine"):
        RewardModel.load(mlp, backend="numpy")


def test_every_bundled_model_runs_on_the_numpy_backend():
    """The bundled models are the improved preset's linear nets: all of them fold."""
    folders = sorted(p for p in bundled_models_dir().iterdir() if (p / "model.onnx").is_file())
    assert folders
    assert {p.name: RewardModel.load(p).backend for p in folders} == {
        p.name: "numpy" for p in folders
    }


def test_unreadable_bytes_are_not_folded():
    for data in (b"", b"\xff\xff\xff", b"\x3a\x05abc"):
        assert compile_affine(data, "obs", None, 3, 0) is None
    with pytest.raises(ValueError, match="cannot fold this ONNX graph"):
        read_graph(b"\x3a\x7f")  # a graph field longer than the data


def test_a_fold_that_disagrees_is_not_used(tmp_path, monkeypatch):
    path = make_linear_model(tmp_path / "m.onnx", obs_dim=3)
    good = compile_affine(path.read_bytes(), "obs", None, 3, 0)
    good._t += 0.01  # a folding bug, as the check at load would see it
    monkeypatch.setattr("gym_drex.reward_model.compile_affine", lambda *a, **k: good)
    assert RewardModel.load(path).backend == "onnxruntime"
    with pytest.raises(ValueError, match="disagrees with onnxruntime"):
        RewardModel.load(path, backend="numpy")


def test_backend_choice_and_its_environment_variable(tmp_path, monkeypatch):
    path = make_linear_model(tmp_path / "m.onnx", obs_dim=3)
    assert RewardModel.load(path).backend == "numpy"
    monkeypatch.setenv(BACKEND_ENV, "onnxruntime")
    model = RewardModel.load(path)
    assert model.backend == "onnxruntime" and "backend='onnxruntime'" in repr(model)
    assert pickle.loads(pickle.dumps(RewardModel.load(path, backend="numpy"))).backend == "numpy"
    monkeypatch.setenv(BACKEND_ENV, "gpu")
    with pytest.raises(ValueError, match=rf"`{BACKEND_ENV}` should be one of .*'gpu'"):
        RewardModel.load(path)
    with pytest.raises(ValueError, match=r"`backend` should be one of .*Received 'fast'"):
        RewardModel.load(path, backend="fast")


def test_one_row_errors_are_the_slow_paths(tmp_path):
    """Shapes the fast path cannot take fall through to the checks that name them."""
    model = RewardModel.load(make_linear_model(tmp_path / "m.onnx", obs_dim=3, act_dim=1))
    assert model.backend == "numpy"
    with pytest.raises(ValueError, match=r"`obs` should have shape \(3,\)"):
        model.reward_one(np.zeros(4), np.zeros(1))
    with pytest.raises(ValueError, match="`act` should be given"):
        model.reward_one(np.zeros(3))
    # A (1, 3) row is what the onnxruntime path accepted too.
    assert model.reward_one(np.ones((1, 3)), np.ones(1)) == pytest.approx(
        model.reward_one(np.ones(3), np.ones(1)), abs=1e-6
    )
    # Integer rows are cast, as onnxruntime's path casts them.
    assert model(np.ones((2, 3), np.int64), np.ones((2, 1), np.int64)).dtype == np.float32


def test_the_module_reads_onnx_without_the_onnx_package(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "onnx", None)  # importing it now fails
    path = bundled_models_dir() / "halfcheetah" / "model.onnx"
    nodes, inits = _affine.read_graph(path.read_bytes())
    assert [n.op for n in nodes][:3] == ["Sub", "Div", "Gemm"]
    assert nodes[2].attrs == {"transB": 1} and inits["m0_w0"].shape == (1, 17)


@pytest.mark.parametrize("raw", [True, False])
def test_tensors_stored_as_typed_fields_are_read(raw):
    """Exporters write weights as raw bytes or as float/double/int64 fields: both."""
    from onnx import TensorProto, helper

    def tensor(name, kind, dtype, values):
        arr = np.asarray(values, dtype)
        vals = arr.astype(arr.dtype.newbyteorder("<")).tobytes() if raw else arr.reshape(-1)
        return helper.make_tensor(name, kind, list(arr.shape), vals, raw=raw)

    def model(weight_type, weight_dtype, first=()):
        inits = [
            tensor("W", weight_type, weight_dtype, [[0.5], [-1.25], [2.0]]),
            tensor("B", TensorProto.FLOAT, np.float32, [0.25]),
            tensor("S", TensorProto.INT64, np.int64, [-1]),
        ]
        w = "W32" if first else "W"
        nodes = [*first, helper.make_node("Gemm", ["obs", w, "B"], ["z"], alpha=2.0, beta=-1.0),
                 helper.make_node("Reshape", ["z", "S"], ["reward"])]  # fmt: skip
        graph = helper.make_graph(
            nodes, "g", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 3])],
            [helper.make_tensor_value_info("reward", TensorProto.FLOAT, ["N"])],
            initializer=inits,
        )  # fmt: skip
        proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        return proto.SerializeToString()

    cast = (helper.make_node("Cast", ["W"], ["W32"], to=TensorProto.FLOAT),)
    data = model(TensorProto.DOUBLE, np.float64, cast)
    _, tensors = read_graph(data)
    assert tensors["W"].tolist() == [[0.5], [-1.25], [2.0]]
    assert tensors["B"].tolist() == [0.25] and tensors["S"].tolist() == [-1]
    assert compile_affine(data, "obs", None, 3, 0) is None  # Cast is not folded
    fast = compile_affine(model(TensorProto.FLOAT, np.float32), "obs", None, 3, 0)
    x = np.array([[1.0, 2.0, 3.0]])
    assert fast.batch(x).tolist() == [2.0 * (0.5 - 2.5 + 6.0) - 0.25]
