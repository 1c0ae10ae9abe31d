"""Tests for gym_drex/demos.py: the Demonstrations type and the demos.npz format."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from gym_drex import Demonstrations
from gym_drex._format import space_to_json
from gym_drex.demos import SCHEMA_VERSION, DemonstrationsError, flatten_batch


def make_demos(lengths=(3, 2), obs_dim=3, act_dim=1, env_id="Pendulum-v1", **kw):
    rng = np.random.default_rng(0)
    n, e = sum(lengths), len(lengths)
    fields = dict(
        obs=rng.normal(size=(n + e, obs_dim)),
        acts=rng.uniform(-2, 2, size=(n, act_dim)).astype(np.float32),
        lengths=np.array(lengths),
        env_id=env_id,
        rews=rng.normal(size=n),
        terminations=np.zeros(n, bool),
        truncations=np.isin(np.arange(n), np.cumsum(lengths) - 1),
    )
    fields.update(kw)
    return Demonstrations(**fields)


def raw_arrays(demos: Demonstrations) -> dict[str, np.ndarray]:
    """The arrays `save` would write, to be tampered with by a test."""
    return {
        "obs": demos.obs,
        "acts": demos.acts,
        "lengths": demos.lengths,
        "rews": demos.rews,
        "env_id": np.array(demos.env_id),
        "schema_version": np.array(SCHEMA_VERSION),
    }


def write(tmp_path, name="demos.npz", **arrays):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


# -- round trip ----------------------------------------------------------------------


def test_round_trip(tmp_path):
    demos = make_demos(env_kwargs={"g": 9.81}, meta={"note": "x"})
    path = tmp_path / "demos.npz"
    demos.save(path)
    back = Demonstrations.load(path, env="Pendulum-v1")
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0o600
    for key in ("obs", "acts", "lengths", "rews", "terminations", "truncations"):
        a, b = getattr(demos, key), getattr(back, key)
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype, key
    assert back.env_id == "Pendulum-v1"
    assert back.env_kwargs == {"g": 9.81}
    assert back.meta == {"note": "x"}
    np.testing.assert_allclose(back.returns, demos.returns)
    with np.load(path, allow_pickle=False) as npz:
        assert int(npz["schema_version"]) == SCHEMA_VERSION
        assert npz["env_id"].shape == () and npz["env_id"].dtype.kind == "U"
        assert json.loads(str(npz["env_kwargs"])) == {"g": 9.81}


def test_minimal_file_without_optional_keys(tmp_path):
    d = make_demos()
    path = write(
        tmp_path,
        obs=d.obs,
        acts=d.acts,
        lengths=d.lengths,
        env_id=np.array("Pendulum-v1"),
        schema_version=np.array(1),
    )
    back = Demonstrations.load(path)
    assert back.rews is None and back.returns is None and back.env_kwargs == {}


def test_accessors():
    d = make_demos(lengths=(3, 2))
    assert (d.n_episodes, d.n_steps, d.obs_dim) == (2, 5, 3)
    o0, a0 = d.episode(0)
    o1, a1 = d.episode(-1)
    np.testing.assert_array_equal(o0, d.obs[:4])
    np.testing.assert_array_equal(o1, d.obs[4:])
    np.testing.assert_array_equal(a1, d.acts[3:])
    assert [len(a) for _, a in d.episodes()] == [3, 2]
    s, a = d.transitions()
    np.testing.assert_array_equal(s, np.concatenate([d.obs[:3], d.obs[4:6]]))
    assert a.shape == (5, 1)
    s1, a1 = d.scored_steps()  # the observation each action leads to
    np.testing.assert_array_equal(s1, np.concatenate([d.obs[1:4], d.obs[5:7]]))
    np.testing.assert_array_equal(a1, d.acts)
    np.testing.assert_allclose(d.returns, [d.rews[:3].sum(), d.rews[3:].sum()])
    with pytest.raises(IndexError, match="`i` should be in"):
        d.episode(2)
    assert "n_episodes=2" in repr(d)


def test_frozen_and_casts():
    d = make_demos(acts=np.array([0, 1, 1, 0, 1], dtype=np.int32), env_id="CartPole-v1")
    assert d.acts.dtype == np.int64
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.env_id = "other"
    assert d.with_obs_dtype(np.float32).obs.dtype == np.float32


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "demos.npz"
    make_demos().save(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(KeyboardInterrupt):
        make_demos(lengths=(1,)).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["demos.npz"]


# -- key names and schema ------------------------------------------------------------


@pytest.mark.parametrize(
    "wrong, right",
    [("observations", "obs"), ("actions", "acts"), ("lenghts", "lengths"), ("rewards", "rews")],
)
def test_misspelt_key_suggests_nearest(tmp_path, wrong, right):
    arrays = raw_arrays(make_demos())
    arrays[wrong] = arrays.pop(right)
    path = write(tmp_path, **arrays)
    # the hint is in brackets, so that the sentence after it does not start with "?."
    want = rf"demos.npz: unknown key `{wrong}` \(did you mean `{right}`\?\)\. Expected"
    with pytest.raises(DemonstrationsError, match=want):
        Demonstrations.load(path)


def test_missing_key(tmp_path):
    arrays = raw_arrays(make_demos())
    del arrays["lengths"]
    with pytest.raises(DemonstrationsError, match="missing required key `lengths`"):
        Demonstrations.load(write(tmp_path, **arrays))


@pytest.mark.parametrize(
    "version, match",
    [
        (np.array(2), "`schema_version` in demos.npz is 2, but this gym-drex reads version 1"),
        (np.array(0), "is 0, but this gym-drex reads version 1"),
        (np.array("1"), "`schema_version` in demos.npz should be a 0-d integer"),
        (np.array([1]), "should be a 0-d integer"),
    ],
)
def test_schema_version(tmp_path, version, match):
    arrays = raw_arrays(make_demos())
    arrays["schema_version"] = version
    with pytest.raises(DemonstrationsError, match=match):
        Demonstrations.load(write(tmp_path, **arrays))


def test_env_id_must_be_string(tmp_path):
    arrays = raw_arrays(make_demos())
    arrays["env_id"] = np.array(3)
    with pytest.raises(DemonstrationsError, match="`env_id` in demos.npz should be a 0-d string"):
        Demonstrations.load(write(tmp_path, **arrays))


def test_bad_json_key(tmp_path):
    arrays = raw_arrays(make_demos())
    arrays["env_kwargs"] = np.array("{not json")
    with pytest.raises(DemonstrationsError, match="`env_kwargs` in demos.npz is not valid JSON"):
        Demonstrations.load(write(tmp_path, **arrays))


# -- never unpickle ------------------------------------------------------------------


def test_object_array_refused(tmp_path):
    arrays = raw_arrays(make_demos())
    arrays["acts"] = np.array([np.zeros(1)] * 5 + [None], dtype=object)[:5]
    path = write(tmp_path, **arrays)  # np.savez pickles object arrays
    with pytest.raises(DemonstrationsError, match="`acts` in demos.npz is an object array"):
        Demonstrations.load(path)


def test_pickle_file_refused(tmp_path):
    path = tmp_path / "demos.npz"

    class Evil:
        def __reduce__(self):
            return (pytest.fail, ("unpickled!",))

    path.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(DemonstrationsError, match="demos.npz is not an .npz archive"):
        Demonstrations.load(path)


def test_object_array_in_memory_refused():
    with pytest.raises(DemonstrationsError, match="`obs` in <memory> is an object array"):
        make_demos(obs=np.empty((7, 3), dtype=object))


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        Demonstrations.load(tmp_path / "nope.npz")


# -- shapes, dtypes, values -----------------------------------------------------------


@pytest.mark.parametrize(
    "key, value, match",
    [
        (
            "obs",
            np.zeros((6, 3)),
            "`obs` in demos.npz has 6 rows, but `lengths` .2 episodes, 5 steps. needs 7",
        ),
        ("obs", np.zeros(7), r"`obs` in demos.npz should be 2-D \(rows, obs_dim\)"),
        ("acts", np.zeros((4, 1)), "`acts` in demos.npz has 4 rows, but `lengths` .* needs 5"),
        ("rews", np.zeros(4), r"`rews` in demos.npz has shape \(4,\), but .* needs \(5,\)"),
        ("lengths", np.array([[3, 2]]), "`lengths` in demos.npz should be 1-D"),
        ("obs", np.full((7, 3), "a"), "`obs` in demos.npz should be a numeric array"),
        ("acts", np.full((5, 1), "a"), "`acts` in demos.npz should be float"),
        ("lengths", np.array([2.5, 2.5]), "`lengths` in demos.npz should be integers"),
        ("rews", np.full(5, "x"), "`rews` in demos.npz should be float"),
    ],
)
def test_shape_and_dtype_errors(tmp_path, key, value, match):
    arrays = raw_arrays(make_demos())
    arrays[key] = value
    with pytest.raises(DemonstrationsError, match=match):
        Demonstrations.load(write(tmp_path, **arrays))


def test_flags_must_be_bool_and_only_at_episode_end(tmp_path):
    d = make_demos()
    with pytest.raises(DemonstrationsError, match="`terminations` in <memory> should be bool"):
        make_demos(terminations=np.full(5, 0.5))
    flags = np.zeros(5, bool)
    flags[1] = True
    with pytest.raises(
        DemonstrationsError,
        match="`truncations` in demos.npz is True at step 1 of episode 0, which has 3 steps",
    ):
        arrays = raw_arrays(d)
        arrays["truncations"] = flags
        Demonstrations.load(write(tmp_path, **arrays))
    # 0/1 integers are accepted and become bool
    assert make_demos(terminations=np.zeros(5, int)).terminations.dtype == bool


@pytest.mark.parametrize("key", ["obs", "acts", "rews"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_and_inf(tmp_path, key, bad):
    arrays = raw_arrays(make_demos())
    arr = arrays[key].copy()
    arr.reshape(-1)[2] = bad
    arrays[key] = arr
    kind = "NaN" if np.isnan(bad) else "inf"
    with pytest.raises(DemonstrationsError, match=f"`{key}` in demos.npz contains {kind}"):
        Demonstrations.load(write(tmp_path, **arrays))


def test_empty(tmp_path):
    arrays = raw_arrays(make_demos())
    arrays.update(
        obs=np.zeros((0, 3)), acts=np.zeros((0, 1)), lengths=np.zeros(0, int), rews=np.zeros(0)
    )
    with pytest.raises(DemonstrationsError, match="demos.npz contains no episodes"):
        Demonstrations.load(write(tmp_path, **arrays))
    with pytest.raises(DemonstrationsError, match="episode 1 has 0 steps"):
        make_demos(lengths=(5, 0), obs=np.zeros((7, 3)))
    with pytest.raises(DemonstrationsError, match="`episodes` is empty"):
        Demonstrations.from_episodes("Pendulum-v1", [])


def test_short_episode(tmp_path):
    path = tmp_path / "demos.npz"
    make_demos(lengths=(60, 40, 70)).save(path)
    Demonstrations.load(path, min_length=40)
    with pytest.raises(
        DemonstrationsError,
        match=r"episode 1 in demos.npz has 40 steps, but `min_length` is 50 \(the snippet "
        r"length\); 1 of 3 episodes are too short",
    ):
        Demonstrations.load(path, min_length=50)


# -- against an env ------------------------------------------------------------------


def test_env_obs_mismatch_message(tmp_path):
    path = tmp_path / "demos.npz"
    make_demos(obs_dim=17, env_id="Hopper-v5", acts=np.zeros((5, 3))).save(path)
    with pytest.raises(
        DemonstrationsError,
        match="`obs` in demos.npz has 17 columns, but Hopper-v5 observations have 11",
    ):
        Demonstrations.load(path, env="Hopper-v5")


def test_env_action_mismatch(tmp_path):
    path = tmp_path / "demos.npz"
    make_demos(act_dim=2).save(path)
    with pytest.raises(
        DemonstrationsError,
        match=r"`acts` in demos.npz has per-step shape \(2,\), but Pendulum-v1's action "
        r"space is a Box of shape \(1,\)",
    ):
        Demonstrations.load(path, env=gym.make("Pendulum-v1"))


def test_env_actions_out_of_bounds_warn(tmp_path):
    """The env clips them and behaviour cloning cannot reach them: say so, naming a row."""
    path = tmp_path / "demos.npz"
    acts = np.array([[0.5], [1.0], [-2.0], [150.0], [3.0]], np.float32)
    make_demos(acts=acts).save(path)
    with pytest.warns(UserWarning, match=r"`acts` in demos.npz: 40.0% of the action values "
                                         r"lie outside Pendulum-v1's action bounds \(first at "
                                         r"row 3: \[150.0\] against low \[-2.0\], high"):
        Demonstrations.load(path, env="Pendulum-v1")
    make_demos(acts=np.clip(acts, -2, 2)).save(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Demonstrations.load(path, env="Pendulum-v1")


def test_env_discrete_actions(tmp_path):
    d = make_demos(obs_dim=4, env_id="CartPole-v1", acts=np.array([0, 1, 1, 0, 1]))
    d.validate("CartPole-v1")
    bad = make_demos(obs_dim=4, env_id="CartPole-v1", acts=np.array([0, 1, 2, 0, 1]))
    with pytest.raises(DemonstrationsError, match=r"values in \[0, 2\], but CartPole-v1's"):
        bad.validate("CartPole-v1")
    floats = make_demos(obs_dim=4, env_id="CartPole-v1", acts=np.zeros((5, 1)))
    with pytest.raises(DemonstrationsError, match="expected a 1-D integer array"):
        floats.validate("CartPole-v1")


def test_recorded_spaces_checked(tmp_path):
    with pytest.raises(DemonstrationsError, match=r"its `obs_space` \(Box\) flattens to 4"):
        make_demos(obs_space={"type": "Box", "shape": [4], "dtype": "float32"})
    d = make_demos(obs_space={"type": "Box", "shape": [3, 1], "dtype": "float32"})
    with pytest.raises(DemonstrationsError, match="`obs_space` in <memory> is .* but Pendulum-v1"):
        d.validate("Pendulum-v1")
    with pytest.raises(DemonstrationsError, match="its `act_space`"):
        make_demos(act_space={"type": "Box", "shape": [2], "dtype": "float32"})


def test_env_id_mismatch_warns():
    with pytest.warns(UserWarning, match="`env_id` in <memory> is 'Pendulum-v1'"):
        make_demos(obs_dim=4, acts=np.array([0, 1, 1, 0, 1])).validate("CartPole-v1")


# -- Dict observations ----------------------------------------------------------------

DICT_SPACE = spaces.Dict(
    {
        "pos": spaces.Box(-1, 1, (2,)),
        "goal": spaces.Discrete(3),
        "img": spaces.Box(0, 1, (2, 2)),
    }
)


def test_flatten_batch_matches_gymnasium():
    DICT_SPACE.seed(0)
    samples = [DICT_SPACE.sample() for _ in range(6)]
    batch = {k: np.stack([s[k] for s in samples]) for k in DICT_SPACE.spaces}
    expected = np.stack([spaces.flatten(DICT_SPACE, s) for s in samples])
    np.testing.assert_allclose(flatten_batch(DICT_SPACE, batch), expected)
    np.testing.assert_allclose(flatten_batch(DICT_SPACE, samples), expected)
    tup = spaces.Tuple((spaces.Discrete(2, start=1), spaces.MultiDiscrete([2, 3])))
    tup.seed(0)
    ts = [tup.sample() for _ in range(4)]
    batch = (np.array([t[0] for t in ts]), np.stack([t[1] for t in ts]))
    np.testing.assert_allclose(
        flatten_batch(tup, batch), np.stack([spaces.flatten(tup, t) for t in ts])
    )


def test_dict_observations_round_trip(tmp_path):
    DICT_SPACE.seed(1)
    eps = []
    for t in (3, 2):
        samples = [DICT_SPACE.sample() for _ in range(t + 1)]
        obs = {k: np.stack([s[k] for s in samples]) for k in DICT_SPACE.spaces}
        eps.append({"obs": obs, "acts": np.zeros((t, 2)), "rews": np.ones(t)})
    d = Demonstrations.from_episodes("DictEnv-v0", eps, obs_space=DICT_SPACE)
    assert d.obs.shape == (7, spaces.flatdim(DICT_SPACE)) == (7, 9)
    assert d.obs_space == space_to_json(DICT_SPACE)
    path = tmp_path / "demos.npz"
    d.save(path)
    back = Demonstrations.load(path)
    assert back.obs_space == d.obs_space
    np.testing.assert_array_equal(back.obs, d.obs)


def test_dict_observations_against_env():
    class DictEnv(gym.Env):
        observation_space = DICT_SPACE
        action_space = spaces.Box(-1, 1, (2,))

    d = Demonstrations.from_episodes(
        "DictEnv-v0",
        [{"obs": [DICT_SPACE.sample() for _ in range(3)], "acts": np.zeros((2, 2))}],
        obs_space=DICT_SPACE,
    )
    d.validate(DictEnv())

    class WiderDictEnv(DictEnv):
        observation_space = spaces.Dict({**DICT_SPACE.spaces, "pos": spaces.Box(-1, 1, (3,))})

    with pytest.raises(
        DemonstrationsError,
        match="`obs` in <memory> has 9 columns, but WiderDictEnv observations have 10 once "
        "flattened",
    ):
        d.validate(WiderDictEnv())

    class SameSizeDictEnv(DictEnv):  # 9 columns too, in another layout
        observation_space = spaces.Dict(
            {**DICT_SPACE.spaces, "pos": spaces.Box(-1, 1, (3,)), "goal": spaces.Discrete(2)}
        )

    with pytest.raises(
        DemonstrationsError, match="`obs_space` in <memory> is .*, but SameSizeDictEnv's"
    ):
        d.validate(SameSizeDictEnv())


def test_from_episodes_errors():
    ep = {"obs": np.zeros((2, 3)), "acts": [[0.0]]}
    one = r"a list of episodes.*Received dict \(one episode\? pass \[episode\]\)"
    with pytest.raises(DemonstrationsError, match=one):
        Demonstrations.from_episodes("Pendulum-v1", ep)
    with pytest.raises(DemonstrationsError, match="episode 1 should be a dict .* Received tuple"):
        Demonstrations.from_episodes("Pendulum-v1", [ep, (ep["obs"], ep["acts"])])
    assert Demonstrations.from_episodes("Pendulum-v1", (e for e in [ep, ep])).n_episodes == 2
    with pytest.raises(DemonstrationsError, match="`obs` of episode 0 has 2 rows, but its 2"):
        Demonstrations.from_episodes("Pendulum-v1", [{"obs": np.zeros((2, 3)), "acts": [[0], [0]]}])
    with pytest.raises(DemonstrationsError, match=r"`observations` \(did you mean `obs`\?\)"):
        Demonstrations.from_episodes("Pendulum-v1", [{"observations": 0, "acts": 0}])
    with pytest.raises(DemonstrationsError, match="holds Dict observations; pass `obs_space`"):
        Demonstrations.from_episodes("D-v0", [{"obs": {"a": np.zeros((2, 1))}, "acts": [0]}])
    with pytest.raises(DemonstrationsError, match="`rews` is given for some episodes but not"):
        Demonstrations.from_episodes(
            "Pendulum-v1",
            [
                {"obs": np.zeros((2, 3)), "acts": [[0]], "rews": [1.0]},
                {"obs": np.zeros((2, 3)), "acts": [[0]]},
            ],
        )
