"""Tests of gym_drex/reward_model.py."""

from __future__ import annotations

import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gym_drex._format import META_KEYS
from gym_drex.reward_model import RewardModel, session_options
from gym_drex.testing import make_linear_model, write_model_folder

W3 = np.array([0.5, -1.0, 2.0])


def reference(obs, w=W3, b=0.0):
    return np.tanh(np.asarray(obs, np.float64) @ w + b)


# ------------------------------------------------------------------ loading
def test_load_file(make_onnx):
    path = make_onnx(obs_dim=3, weights=W3, env_id="Pendulum-v1")
    model = RewardModel.load(path)
    assert (model.path, model.onnx_path, model.card) == (path, path, None)
    assert (model.obs_dim, model.act_dim, model.uses_action) == (3, 0, False)
    assert (model.id, model.env_id, model.env_kwargs) == ("DREX-Pendulum-v0", "Pendulum-v1", {})
    assert model.obs_space == {"type": "Box", "shape": [3], "dtype": "float32"}
    assert model.metadata[META_KEYS["format_version"]] == "1"
    assert "Pendulum-v1" in repr(model)


def test_load_folder_uses_card(tmp_path):
    folder = write_model_folder(
        tmp_path / "m", model_id="DREX-Other-v3", env_id="HalfCheetah-v5",
        env_kwargs={"ctrl_cost_weight": 0.2},
    )
    model = RewardModel.load(folder)
    assert model.path == folder and model.onnx_path == folder / "model.onnx"
    assert model.card["id"] == model.id == "DREX-Other-v3"
    assert model.env_kwargs == {"ctrl_cost_weight": 0.2}
    assert model.card["metrics"]["pearson"] == 0.8


def test_folder_without_card_loads(tmp_path):
    make_linear_model(tmp_path / "m" / "model.onnx", obs_dim=3)
    assert RewardModel.load(tmp_path / "m").card is None


def test_session_options():
    so = session_options()
    assert so.intra_op_num_threads == 1 and so.inter_op_num_threads == 1
    assert so.execution_mode.name == "ORT_SEQUENTIAL"
    assert so.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert so.get_session_config_entry("session.inter_op.allow_spinning") == "0"


# ------------------------------------------------------------------ calls
def test_batched_call_matches_formula(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=W3, bias=0.25))
    obs = np.random.default_rng(0).normal(size=(7, 3))
    out = model(obs)
    assert out.dtype == np.float32 and out.shape == (7,)
    np.testing.assert_allclose(out, reference(obs, b=0.25), rtol=1e-5, atol=1e-6)
    assert model(obs[:0]).shape == (0,)


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, (4, 3), elements=st.floats(-1e3, 1e3)))
def test_call_and_reward_one_agree_with_formula(obs):
    model = _shared_model()
    # The model computes in float32 from float32 inputs (the ONNX contract), so where
    # large terms cancel, w . obs carries float32 rounding of the order of
    # eps32 * sum |w_i obs_i| (Hypothesis found 1.8e-5 at |obs| ~ 1e3): the reference
    # takes the same float32 inputs, and the bound scales with the terms.
    obs32 = obs.astype(np.float32).astype(np.float64)
    bound = 1e-5 + 4 * np.finfo(np.float32).eps * (np.abs(obs32) @ np.abs(W3))
    assert np.all(np.abs(model(obs) - reference(obs32)) <= bound)
    for row, want in zip(obs, model(obs), strict=True):
        assert model.reward_one(row) == pytest.approx(float(want), rel=1e-6, abs=1e-6)


_CACHE: dict = {}


def _shared_model() -> RewardModel:
    if "m" not in _CACHE:
        import tempfile
        from pathlib import Path

        _CACHE["m"] = RewardModel.load(
            make_linear_model(Path(tempfile.mkdtemp()) / "m.onnx", obs_dim=3, weights=W3)
        )
    return _CACHE["m"]


def test_action_model(make_onnx):
    w = np.array([1.0, 1.0, 10.0, -10.0])
    model = RewardModel.load(make_onnx(obs_dim=2, act_dim=2, weights=w, tanh=False))
    assert model.uses_action and model.act_dim == 2
    out = model([[1, 2]], [[0.5, 0.25]])
    np.testing.assert_allclose(out, [3 + 5 - 2.5])
    assert model.reward_one(np.array([1, 2]), np.array([0.5, 0.25])) == pytest.approx(5.5)
    with pytest.raises(ValueError, match=r"`act` should be given.*Received None"):
        model([[1, 2]])
    with pytest.raises(ValueError, match=r"`act` should be given"):
        model.reward_one(np.zeros(2))
    with pytest.raises(ValueError, match=r"`act` should have shape \(1, 2\).*Received \(1, 3\)"):
        model([[1, 2]], [[1, 2, 3]])
    with pytest.raises(ValueError, match=r"`act` should have shape \(2,\)\. Received \(3,\)"):
        model.reward_one(np.zeros(2), np.zeros(3))


def test_act_is_ignored_by_obs_only_model(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=W3))
    np.testing.assert_allclose(model(np.ones((1, 3)), np.ones((1, 9))), reference(np.ones((1, 3))))


@pytest.mark.parametrize(
    "obs, match",
    [
        (np.zeros(3), r"`obs` should have shape \(N, 3\)\. Received \(3,\) \(use reward_one"),
        (np.zeros((2, 4)), r"`obs` should have shape \(N, 3\)\. Received \(2, 4\)"),
        (np.zeros((2, 3, 1)), r"Received \(2, 3, 1\)"),
    ],
)
def test_call_rejects_bad_obs(make_onnx, obs, match):
    with pytest.raises(ValueError, match=match):
        RewardModel.load(make_onnx(obs_dim=3))(obs)


@pytest.mark.parametrize("backend", ["auto", "onnxruntime"])
def test_reward_one_rejects_bad_obs(make_onnx, backend):
    model = RewardModel.load(make_onnx(obs_dim=3, act_dim=2), backend=backend)
    act = np.zeros(2)
    with pytest.raises(ValueError, match=r"`obs` should have shape \(3,\)\. Received \(4,\)"):
        model.reward_one(np.zeros(4), act)
    # assignment into the row buffer would have broadcast these, or made None a NaN
    for obs, found in [(1.0, r"\(\)"), (np.zeros((2, 3)), r"\(2, 3\)")]:
        with pytest.raises(ValueError, match=rf"`obs` should have shape \(3,\)\. Received {found}"):
            model.reward_one(obs, act)
    with pytest.raises(ValueError, match=r"`obs` should be a real-valued array .* dtype object"):
        model.reward_one(None, act)
    with pytest.raises(ValueError, match=r"`obs` should be a real-valued array .* complex128"):
        model.reward_one(np.zeros(3, complex), act)
    with pytest.raises(ValueError, match=r"`act` should have shape \(2,\)\. Received \(\)"):
        model.reward_one(np.zeros(3), 0.5)
    with pytest.raises(ValueError, match=r"`obs` should be a real-valued array .* <U1"):
        model([["a"] * 3], np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"`act` should be a real-valued array .* complex128"):
        model(np.zeros((1, 3)), np.zeros((1, 2), complex))


@pytest.mark.parametrize("act_dim", [0, 2])
def test_slow_paths_match_fast_paths(make_onnx, act_dim):
    model = RewardModel.load(make_onnx(obs_dim=3, act_dim=act_dim))
    rng = np.random.default_rng(1)
    obs, act = rng.normal(size=(5, 3)), rng.normal(size=(5, act_dim))
    fast = model(obs, act)
    assert model._bound is not None and model._run is not None
    bound = [model.reward_one(o, a) for o, a in zip(obs, act, strict=True)]
    np.testing.assert_allclose(bound, fast, rtol=1e-6)
    model._run = model._bound = None  # as if onnxruntime had no private `_sess`
    np.testing.assert_array_equal(model(obs, act), fast)
    plain = [model.reward_one(o, a) for o, a in zip(obs, act, strict=True)]
    np.testing.assert_array_equal(plain, bound)


def test_bound_path_with_column_output(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=W3, batch_output=False))
    assert model.reward_one(np.ones(3)) == pytest.approx(float(reference(np.ones((1, 3)))[0]))


def test_pickles_by_path_for_multiprocessing(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=W3))
    clone = pickle.loads(pickle.dumps(model))
    assert clone.path == model.path and clone is not model
    np.testing.assert_array_equal(clone(np.ones((2, 3))), model(np.ones((2, 3))))


# ------------------------------------------------------------- non-finite
@pytest.mark.parametrize("bias", [np.nan, np.inf])
def test_nonfinite_model_refused_at_load(make_onnx, bias):
    with pytest.raises(ValueError, match=r"should return finite rewards.*1 non-finite"):
        RewardModel.load(make_onnx(obs_dim=3, bias=bias, tanh=False))


def test_nonfinite_reward_raises_at_call(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=np.ones(3), tanh=False))
    obs = np.array([[0, 0, 0], [3e38, 3e38, 3e38]], np.float32)
    with pytest.raises(ValueError, match=r"finite rewards.*row 1: inf"):
        model(obs)
    with pytest.raises(ValueError, match=r"finite rewards.*inf"):
        model.reward_one(obs[1])


# ------------------------------------------------------------------ bad files
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"`path` should be a \.onnx file.*does not exist"):
        RewardModel.load(tmp_path / "nope.onnx")


def test_folder_without_model(tmp_path):
    (tmp_path / "card.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"should hold model\.onnx\. Found \['card"):
        RewardModel.load(tmp_path)


@pytest.mark.parametrize("content", [b"", b"this is not a protobuf \x00\xff\x12"])
def test_not_onnx(tmp_path, content):
    path = tmp_path / "junk.onnx"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=r"`path` should be an ONNX model\. onnxruntime cannot"):
        RewardModel.load(path)


def test_bare_onnx_loads_with_warning(make_onnx):
    path = make_onnx(obs_dim=3, weights=W3, metadata=False, input_names=("x", "a"),
                     batch_output=False)
    with pytest.warns(UserWarning, match=r"no gym-drex metadata; loading it anyway.*obs_dim 3"):
        model = RewardModel.load(path)
    assert model.env_id is None and model.obs_space is None and model.id is None
    np.testing.assert_allclose(model(np.ones((2, 3))), reference(np.ones((2, 3))), rtol=1e-6)
    model.check_spaces(gym.make("Pendulum-v1"))  # size check only
    with pytest.raises(ValueError, match=r"flattened size 3.*flattened size 4"):
        model.check_spaces(gym.make("CartPole-v1"))


def test_bare_onnx_with_action_input(make_onnx):
    path = make_onnx(obs_dim=3, act_dim=1, metadata=False)
    with pytest.warns(UserWarning, match=r"act_dim 1"):
        assert RewardModel.load(path).uses_action


def test_bare_onnx_with_wrong_shapes_is_refused(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3, 2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 3, 2])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "id.onnx"
    onnx.save(model, path)
    with pytest.raises(ValueError, match=r"no gym-drex metadata, and its graph does not look"):
        RewardModel.load(path)


@pytest.mark.parametrize(
    "version, match",
    [
        ("2", r"should be 1, the format this gym-drex reads\. Received '2'; a newer gym-drex"),
        ("one", r"should be 1.*Received 'one'$"),
    ],
)
def test_unknown_format_version(make_onnx, version, match):
    with pytest.raises(ValueError, match=match):
        RewardModel.load(make_onnx(obs_dim=3, format_version=version))


def _with_meta(tmp_path, **changes):
    """A model whose metadata has some entries replaced (None removes one)."""
    import onnx

    path = make_linear_model(tmp_path / "base.onnx", obs_dim=3, act_dim=changes.pop("_act", 0))
    model = onnx.load(path)
    meta = {p.key: p.value for p in model.metadata_props}
    for key, value in changes.items():
        if value is None:
            meta.pop(META_KEYS[key])
        else:
            meta[META_KEYS[key]] = value
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, meta)
    onnx.save(model, tmp_path / "edited.onnx")
    return tmp_path / "edited.onnx"


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"format_version": None}, r"has gym-drex metadata but no `gym_drex.format_version`"),
        ({"obs_dim": "4"}, r"`gym_drex.obs_dim` in .* says 4, but its 'obs' input has shape"),
        ({"obs_dim": "x"}, r"`gym_drex.obs_dim` in .* should be an integer\. Received 'x'"),
        ({"uses_action": "yes"}, r"`gym_drex.uses_action` .* 'true' or 'false'\. Received 'yes'"),
        ({"uses_action": "true"}, r"uses actions, so it should have a graph input named 'act'"),
        ({"obs_space": "{bad"}, r"`gym_drex.obs_space` in .* should be JSON"),
        ({"env_kwargs": "[1]"}, r"`gym_drex.env_kwargs` .* should be a JSON object"),
        ({"_act": 2, "act_dim": "0"}, r"`gym_drex.act_dim` should be a positive .*Received '0'"),
        ({"_act": 2, "act_dim": "3"}, r"`gym_drex.act_dim` in .* says 3, but its 'act' input"),
    ],
)
def test_inconsistent_metadata(tmp_path, changes, match):
    with pytest.raises(ValueError, match=match):
        RewardModel.load(_with_meta(tmp_path, **changes))


def test_obs_dim_from_graph_when_metadata_lacks_it(tmp_path):
    assert RewardModel.load(_with_meta(tmp_path, obs_dim=None)).obs_dim == 3


def test_card_sha256_mismatch(tmp_path):
    folder = write_model_folder(tmp_path / "m")
    card = json.loads((folder / "card.json").read_text())
    card["sha256"] = "0" * 64
    (folder / "card.json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match=r"`sha256` in .* should match model\.onnx\. Card says 0+"):
        RewardModel.load(folder)


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"])
def test_bad_card(tmp_path, text):
    folder = write_model_folder(tmp_path / "m")
    (folder / "card.json").write_text(text)
    with pytest.raises(ValueError, match=r"card\.json' should be a JSON object"):
        RewardModel.load(folder)


# ------------------------------------------------------------ check_spaces
def test_check_spaces(cheetah_model):
    model = RewardModel.load(cheetah_model)
    model.check_spaces(gym.make("HalfCheetah-v5"))  # float64 env vs float32 model: fine
    model.check_spaces(gym.make_vec("HalfCheetah-v5", 2))
    with pytest.raises(ValueError) as err:
        model.check_spaces(gym.make("Hopper-v5"))
    msg = str(err.value)
    assert "'shape': [17]" in msg and "'shape': [11]" in msg and "'Hopper-v5'" in msg


def test_check_spaces_dict(make_onnx):
    space = spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Box(0, 1, (1,))})
    model = RewardModel.load(make_onnx(obs_dim=3, obs_space=space))

    class Env(gym.Env):
        observation_space = space
        action_space = spaces.Discrete(2)

    model.check_spaces(Env())
    Env.observation_space = spaces.Dict({"a": spaces.Box(0, 1, (1,)), "b": spaces.Box(0, 1, (2,))})
    with pytest.raises(ValueError, match=r"expects observations .*'Dict'.*but env Env has"):
        model.check_spaces(Env())  # same size, different layout
    Env.observation_space = spaces.Graph(spaces.Box(0, 1, (2,)), None)
    with pytest.raises(ValueError, match=r"`observation_space` cannot feed a reward model"):
        model.check_spaces(Env())


def test_check_spaces_action(make_onnx):
    model = RewardModel.load(
        make_onnx(obs_dim=4, act_dim=2, env_id="CartPole-v1", act_space=spaces.Discrete(2))
    )
    model.check_spaces(gym.make("CartPole-v1"))
    bad = RewardModel.load(make_onnx(obs_dim=3, act_dim=2, env_id="Pendulum-v1"))
    with pytest.raises(ValueError, match=r"expects actions .*`action_space`.*flattened size 1"):
        bad.check_spaces(gym.make("Pendulum-v1"))


def test_no_warnings_for_good_model(make_onnx):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RewardModel.load(make_onnx(obs_dim=3))


def test_bound_batches_are_not_aliased_and_capped(make_onnx):
    model = RewardModel.load(make_onnx(obs_dim=3, weights=W3))
    rng = np.random.default_rng(2)
    first = model(rng.normal(size=(8, 3)))
    kept = first.copy()
    for n in range(2, 9):  # more sizes than are bound; the rest take the plain path
        obs = rng.integers(-3, 3, size=(n, 3))  # ints are cast like floats
        np.testing.assert_allclose(model(obs), reference(obs), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(first, kept)  # a later call did not overwrite it
    assert len(model._batches) <= 5
