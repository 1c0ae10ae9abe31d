"""End-to-end fits on a tiny budget (about a second each) and the pipeline's guarantees."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from fit_helpers import pendulum_demos, tiny_config

import gym_drex
from gym_drex import RewardModel
from gym_drex.fit import pipeline

FIXED = np.random.default_rng(99).normal(size=(64, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def demos():
    return pendulum_demos()


@pytest.fixture(scope="module")
def fitted(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "pendulum"
    return gym_drex.fit(demos, config=tiny_config(), out_dir=out)


def test_fit_writes_a_complete_model_folder(fitted):
    names = sorted(p.name for p in fitted.out_dir.iterdir())
    assert names == ["card.json", "model.onnx", "report.json", "report.png"]
    card = json.loads((fitted.out_dir / "card.json").read_text())
    assert card["id"] == "DREX-Pendulum-v0" and card["env_id"] == "Pendulum-v1"
    from gym_drex.store import sha256_file

    assert card["sha256"] == sha256_file(fitted.model_path)
    report = json.loads((fitted.out_dir / "report.json").read_text())
    for key in ("bc", "rollouts", "reward", "export", "total"):
        assert report["times_s"][key] >= 0
    assert 0 <= report["pair_accuracy"]["val"] <= 1
    assert report["held_out"]["n_trajectories"] == 4
    assert len(report["held_out"]["per_level"]) == 4
    assert report["onnx_parity_max_abs_diff"] < 1e-5
    # what a rerun needs to reproduce the model bit for bit (MuJoCo changes rollouts)
    import numpy as np
    import onnx
    import torch

    assert report["versions"]["numpy"] == np.__version__
    assert report["versions"]["onnx"] == onnx.__version__
    assert {"gym_drex", "torch", "gymnasium", "python", "onnxruntime"} <= set(report["versions"])
    assert report["versions"]["torch_cpu"] == torch.backends.cpu.get_cpu_capability()


def test_fit_reports_what_the_reward_pays_for_doing_nothing(fitted, demos):
    """report.json's ``idle``: the reset pose (env seed = fit seed), a zero-action
    rollout and the demos' next observations, scored by the reward that was exported."""
    idle = fitted.report["idle"]
    model = RewardModel.load(fitted.out_dir)
    obs0, _ = gym.make("Pendulum-v1").reset(seed=fitted.card["seed"])
    assert idle["reset_pose"] == pytest.approx(float(model(obs0[None])[0]), abs=1e-5)
    next_obs = np.concatenate([o[1:] for o, _ in demos.episodes()])  # independent of scored_steps
    assert idle["demos"] == pytest.approx(float(model(next_obs).mean()), abs=1e-5)
    assert idle["zero_action_steps"] == 200  # Pendulum never terminates; 200 at most
    assert idle["ratio"] == pytest.approx(idle["reset_pose"] / idle["demos"])


def test_exported_model_matches_torch_and_loads_in_the_runtime(fitted):
    model = RewardModel.load(fitted.out_dir)
    assert model.obs_dim == 3 and not model.uses_action
    np.testing.assert_allclose(model(FIXED), fitted.predict(FIXED), atol=1e-5)


def test_training_and_wrapper_share_the_reward_convention(fitted):
    """The wrapper's reward for (s, a) -> s' is R(s'), the quantity snippets sum."""
    env = gym_drex.LearnedRewardWrapper(gym.make("Pendulum-v1"), fitted.model_path)
    env.reset(seed=0)
    obs, r, *_ = env.step(np.array([0.5], np.float32))
    assert r == pytest.approx(float(fitted.predict(obs[None])[0]), abs=1e-5)


def test_same_seed_same_model(demos, fitted):
    again = gym_drex.fit(demos, config=tiny_config())
    assert np.array_equal(again.predict(FIXED), fitted.predict(FIXED))
    assert again.onnx_bytes == fitted.onnx_bytes


def test_other_seed_other_model(demos, fitted):
    other = gym_drex.fit(demos, config=tiny_config(seed=1))
    assert not np.allclose(other.predict(FIXED), fitted.predict(FIXED))


@pytest.mark.parametrize("preset", ["improved", "drex", "improved+still_pose"])
def test_ground_truth_reward_is_never_used(demos, preset):
    """Fitting where every env reward, and every demo reward, is replaced by noise gives
    the same reward as fitting on the real rewards: the ONNX graphs are identical but for
    the env id in their metadata. Nothing trains on the true reward or selects by it."""
    import dataclasses

    import drex_test_envs  # noqa: F401  (registers DrexTestNoisyPendulum-v0)

    name, _, extra = preset.partition("+")
    cfg = tiny_config(preset=name, still_pose=extra == "still_pose")
    clean = gym_drex.fit(demos, config=cfg)
    noise = np.random.default_rng(7).normal(size=demos.rews.shape) * 1000
    noisy_demos = dataclasses.replace(demos, rews=noise)
    with pytest.warns(UserWarning, match="env_id"):
        noisy = gym_drex.fit(noisy_demos, env_id="DrexTestNoisyPendulum-v0", config=cfg)
    assert np.array_equal(noisy.predict(FIXED), clean.predict(FIXED))
    assert _graph(noisy.onnx_bytes) == _graph(clean.onnx_bytes)
    # ... while the report, which does read the env reward, sees the noise; its idle
    # check reads none.
    assert noisy.report["held_out"]["per_level"] != clean.report["held_out"]["per_level"]
    assert noisy.report["idle"] == clean.report["idle"]
    assert noisy.report["warnings"] == clean.report["warnings"]


def test_still_pose_ranks_the_reset_pose_held_still_below_the_less_noisy_rollouts(
    demos, monkeypatch
):
    """``still_pose``: rollouts_per_level more rollouts in the bank, each one reset
    observation repeated with zero actions, at noise level 0.8; pairs rank them below
    the rollouts at least noise_margin (0.3) less noisy, and one of them gives
    validation pairs only."""
    seen = {}
    real = pipeline.train_reward

    def spy(bank, train_pairs, val_pairs, config, **kw):
        seen.update(bank=bank, train=train_pairs, val=val_pairs)
        return real(bank, train_pairs, val_pairs, config, **kw)

    monkeypatch.setattr(pipeline, "train_reward", spy)
    cfg = tiny_config(still_pose=True)  # levels 0, 0.317, 0.633, 0.95
    result = gym_drex.fit(demos, config=cfg)
    bank, n = seen["bank"], cfg.rollouts_per_level
    assert len(bank.levels) == (cfg.noise_levels + 1) * n
    still = np.flatnonzero(bank.levels == 0.8)
    assert still.tolist() == list(range(cfg.noise_levels * n, (cfg.noise_levels + 1) * n))
    env = gym.make("Pendulum-v1")
    for k, row in enumerate(still):
        obs0, _ = env.reset(seed=cfg.seed * 1_000_003 + 900_000 + k)
        np.testing.assert_allclose(bank.obs[row, : cfg.horizon], np.tile(obs0, (cfg.horizon, 1)))
    p = seen["train"]
    preferred_over_still = bank.levels[p.ri[np.isin(p.rj, still)]]
    assert len(preferred_over_still) and set(preferred_over_still) == set(cfg.levels[:2])
    assert not np.isin(p.ri, still).any()  # nothing is 0.3 noisier than 0.8 here
    val_rows = set(seen["val"].ri) | set(seen["val"].rj)
    assert still[-1] in val_rows and not ({still[-1]} & (set(p.ri) | set(p.rj)))
    assert result.card["fit_config"]["still_pose"] is True


@pytest.mark.parametrize("preset, noise", [("improved", "epsilon"), ("improved", "gaussian"),
                                           ("improved", None), ("drex", None)])  # fmt: skip
def test_presets_and_noise_types_run(demos, preset, noise):
    cfg = tiny_config(preset=preset, noise=noise)
    res = gym_drex.fit(demos, config=cfg)
    assert len(res.reward.nets) == cfg.method.ensemble_size
    assert np.all(np.isfinite(res.predict(FIXED)))
    ran = res.card["fit_config"]
    assert ran["noise"] == (noise or cfg.method.noise)  # the card records what ran
    r = res.predict(FIXED * 100)
    if preset == "improved":  # tanh, shifted by +1 (Pendulum has no termination)
        assert np.all((r >= 0) & (r <= 2)) and ran["offset"] == "floor"
    else:  # the baseline keeps the raw output
        assert res.report["reward_offset"] == 0.0 and ran["offset"] is None
        assert res.report["offset"] == {"rule": "none"}


def _cartpole_demos():
    """Random-action CartPole episodes: its rollouts fall within a few dozen steps."""
    from gym_drex.sources import record

    g = np.random.default_rng(0)
    return record("CartPole-v1", lambda obs: int(g.integers(2)), n_episodes=8)


def test_the_drex_preset_runs_as_drexs_released_code(monkeypatch):
    """Variable-horizon rollouts shorter than a snippet enter the pairs whole, and each
    of the three nets trains on its own pairs (the report counts all of them)."""
    import gym_drex.fit.preferences as preferences

    draws = []
    real = preferences.sample_pairs

    def counted(*args, **kw):
        draws.append((kw["short"], kw["n_pairs"]))
        return real(*args, **kw)

    monkeypatch.setattr(preferences, "sample_pairs", counted)
    cfg = tiny_config(preset="drex", horizon=200, reward_max_epochs=1)
    res = gym_drex.fit(_cartpole_demos(), config=cfg)
    assert draws == [("whole", 200), ("whole", 50), ("whole", 200), ("whole", 200)]
    assert res.report["pairs"]["train"] == 3 * cfg.n_pairs
    assert res.report["rollout_lengths"]["min"] < cfg.method.snippet_length


def test_fit_holds_warnings_until_the_bars_close_and_reports_its_own(demos, monkeypatch):
    """Warnings raised during the stages come out after the last progress bar closes,
    so none lands inside a bar; the fit's own (FitWarning) are also in report.json."""
    from gym_drex.fit.checks import FitWarning

    events = []
    real_close, real_rollouts = pipeline._Progress.close, pipeline.noisy_rollouts

    def close(self):
        if self.bar is not None:
            events.append("bar closed")
        real_close(self)

    def noisy(*a, **kw):
        warnings.warn("a warning from inside a stage", FitWarning, stacklevel=1)
        warnings.warn("an env's own warning", UserWarning, stacklevel=1)
        return real_rollouts(*a, **kw)

    monkeypatch.setattr(pipeline._Progress, "close", close)
    monkeypatch.setattr(pipeline, "noisy_rollouts", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = lambda msg, *a, **k: events.append(str(msg))
        res = gym_drex.fit(demos, config=tiny_config(), progress=True)
    last_close = max(i for i, e in enumerate(events) if e == "bar closed")
    assert events.index("a warning from inside a stage") > last_close
    assert events.index("an env's own warning") > last_close
    assert "a warning from inside a stage" in res.report["warnings"]
    assert "an env's own warning" not in res.report["warnings"]


def test_a_reward_that_pays_for_doing_nothing_ends_with_a_warning(demos, monkeypatch):
    """An idle ratio of 1 or more: the model is still written, with a FitWarning that
    says what to do, also in report.json."""
    import gym_drex.fit.card as card
    from gym_drex.fit.checks import FitWarning

    real = card._idle
    monkeypatch.setattr(card, "_idle", lambda *a: {**real(*a), "ratio": 1.25})
    with pytest.warns(FitWarning, match=r"pays 1.25x as much for holding the reset pose .* "
                                        r"refit with another `seed`"):  # fmt: skip
        res = gym_drex.fit(demos, config=tiny_config())
    (text,) = [w for w in res.report["warnings"] if "1.25x" in w]
    # Pendulum cannot fall, so the still-pose prior (measured on Hopper) is not advised
    assert "random-action demos" in text and "still_pose" not in text
    monkeypatch.setattr(card, "_idle", lambda *a: {**real(*a), "ratio": 0.5})
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitWarning)
        assert gym_drex.fit(demos, config=tiny_config()).report["warnings"] == []


def test_too_few_demo_transitions_are_refused_before_any_work(tmp_path):
    """2 episodes of 10 steps: behaviour cloning would hold out 2 transitions."""
    small = pendulum_demos(n_episodes=2, steps=10)
    with pytest.raises(ValueError, match=r"<memory> holds 20 transitions \(2 episodes\); a fit "
                                         r"needs at least 100"):  # fmt: skip
        gym_drex.fit(small, config=tiny_config(), out_dir=tmp_path / "m")
    assert not (tmp_path / "m").exists()
    enough = pendulum_demos(n_episodes=1, steps=100)  # one episode is enough (D-REX uses one)
    assert gym_drex.fit(enough, config=tiny_config()).report["bc"]["epochs"] >= 1


def test_absorbing_offset_zeroes_the_states_after_termination(monkeypatch):
    """Hopper's fixed-horizon rollouts run past the fall: with the improved preset the
    states after each rollout's would-be termination score 0 on average, so a
    terminating env pays PPO for surviving only where standing up beats lying down."""
    env = gym.make("Hopper-v5")
    eps = []
    for i in range(3):
        o, _ = env.reset(seed=i)
        obs, acts, rews = [o], [], []
        for _ in range(40):
            a = np.zeros(3, np.float32)
            o, r, *_ = env.step(a)
            obs.append(o), acts.append(a), rews.append(r)
        eps.append({"obs": np.array(obs), "acts": np.array(acts), "rews": np.array(rews)})
    demos = gym_drex.Demonstrations.from_episodes("Hopper-v5", eps)
    seen = []
    real = pipeline.noisy_rollouts
    monkeypatch.setattr(pipeline, "noisy_rollouts",
                        lambda *a, **kw: seen.append(real(*a, **kw)) or seen[-1])  # fmt: skip
    cfg = tiny_config(horizon=150)
    res = gym_drex.fit(demos, config=cfg)
    train = seen[0][0]
    after = np.concatenate([r.obs[r.ended + 1 :] for r in train if r.ended is not None])
    assert res.report["rollout_lengths"]["ended"] == sum(r.ended is not None for r in train) > 0
    assert res.report["config"]["offset"] == "absorbing"
    if res.report["offset"]["rule"] == "absorbing":  # the guard did not fire
        assert abs(float(res.predict(after).mean())) < 1e-5
        assert res.report["reward_offset"] != 1.0
    # The same demos with the floor rule: tanh + 1.
    floor = gym_drex.fit(demos, config=tiny_config(horizon=150, offset="floor"))
    assert floor.report["reward_offset"] == 1.0
    np.testing.assert_allclose(floor.predict(after) - 1.0, res.predict(after)
                               - res.report["reward_offset"], atol=1e-6)  # fmt: skip
    # And with "lifted": the same net, its constant between the absorbing one and +1.
    lifted = gym_drex.fit(demos, config=tiny_config(horizon=150, offset="lifted"))
    info = lifted.report["offset"]
    assert lifted.report["config"]["offset"] == "lifted" and info["rule"] in ("absorbing", "lifted")
    assert lifted.report["reward_offset"] <= 1.0
    unshifted = lifted.predict(after) - lifted.report["reward_offset"]
    np.testing.assert_allclose(unshifted, res.predict(after) - res.report["reward_offset"],
                               atol=1e-6)  # fmt: skip


def test_fit_routes_mujoco_warnings(demos, monkeypatch):
    """Inside a fit, MuJoCo's C warnings go through Python's warnings (see _mujoco)."""
    import mujoco

    seen = []
    real = pipeline.noisy_rollouts

    def spy(*a, **kw):
        seen.append(mujoco.get_mju_user_warning())
        return real(*a, **kw)

    monkeypatch.setattr(pipeline, "noisy_rollouts", spy)
    gym_drex.fit(demos, config=tiny_config())
    assert seen and all(h is not None for h in seen) and mujoco.get_mju_user_warning() is None


def _graph(data: bytes) -> bytes:
    import onnx

    proto = onnx.load_from_string(data)
    del proto.metadata_props[:]
    return proto.SerializeToString()


def test_validation_pairs_use_rollouts_training_pairs_do_not(demos, monkeypatch):
    seen = {}
    real = pipeline.train_reward

    def spy(bank, train_pairs, val_pairs, config, **kw):
        seen["train"] = set(train_pairs.ri) | set(train_pairs.rj)
        seen["val"] = set(val_pairs.ri) | set(val_pairs.rj)
        return real(bank, train_pairs, val_pairs, config, **kw)

    monkeypatch.setattr(pipeline, "train_reward", spy)
    gym_drex.fit(demos, config=tiny_config())
    assert seen["val"] and seen["train"] and not (seen["train"] & seen["val"])


def test_existing_output_refused_without_force(demos, fitted):
    before = (fitted.out_dir / "model.onnx").read_bytes()
    with pytest.raises(FileExistsError, match="force"):
        gym_drex.fit(demos, config=tiny_config(), out_dir=fitted.out_dir)
    assert (fitted.out_dir / "model.onnx").read_bytes() == before


def test_force_replaces(demos, tmp_path):
    out = tmp_path / "m"
    out.mkdir()
    (out / "card.json").write_text("{}")  # an earlier model folder
    (out / "stale.txt").write_text("old")
    gym_drex.fit(demos, config=tiny_config(), out_dir=out, force=True)
    assert not (out / "stale.txt").exists() and (out / "model.onnx").exists()


def test_interrupted_fit_leaves_nothing(demos, tmp_path, monkeypatch):
    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "train_reward", interrupt)
    out = tmp_path / "model"
    with pytest.raises(KeyboardInterrupt):
        gym_drex.fit(demos, config=tiny_config(), out_dir=out)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder left either


def test_interrupt_while_writing_leaves_nothing(demos, tmp_path, monkeypatch):
    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "plot_report", interrupt)  # after model.onnx is written
    out = tmp_path / "model"
    with pytest.raises(KeyboardInterrupt):
        gym_drex.fit(demos, config=tiny_config(), out_dir=out)
    assert list(tmp_path.iterdir()) == []


def test_demos_that_do_not_fit_the_env(demos):
    with (
        pytest.warns(UserWarning, match="`env_id` in <memory> is 'Pendulum-v1'"),
        pytest.raises(ValueError, match="3 columns, but Hopper-v5 observations have 11"),
    ):
        gym_drex.fit(demos, env_id="Hopper-v5", config=tiny_config())


def test_fit_from_a_file_and_module_env_id(demos, tmp_path):
    path = tmp_path / "demos.npz"
    demos.save(path)
    with pytest.warns(UserWarning, match=r"`env_id` in .*demos\.npz is 'Pendulum-v1'"):
        res = gym_drex.fit(path, env_id="drex_test_envs:DrexTestNoisyPendulum-v0",
                           config=tiny_config())  # fmt: skip
    assert res.card["id"] == "DREX-DrexTestNoisyPendulum-v0"
    assert res.card["env_id"] == "drex_test_envs:DrexTestNoisyPendulum-v0"
    assert res.card["max_episode_steps"] == 200  # registration reads it without an import


def test_fit_demos_that_carry_a_time_limit(demos, tmp_path):
    """Minari demos carry their dataset's limit in env_kwargs: the rollouts still run to
    the horizon, and the model's id gets the limit as its (one) TimeLimit."""
    from gym_drex.registration import register_models

    res = gym_drex.fit(demos, env_kwargs={"max_episode_steps": 45}, config=tiny_config(),
                       out_dir=tmp_path / "m", model_id="DREX-TestLimited-v0")  # fmt: skip
    assert res.card["env_kwargs"] == {"max_episode_steps": 45}
    assert res.report["rollout_lengths"]["min"] == tiny_config().horizon
    try:
        assert register_models([res.out_dir]) == ["DREX-TestLimited-v0"]
        env = gym.make("DREX-TestLimited-v0")
        assert env.spec.max_episode_steps == 45 and "max_episode_steps" not in env.spec.kwargs
        limits, e = [], env
        while isinstance(e, gym.Wrapper):
            limits += [e._max_episode_steps] if isinstance(e, gym.wrappers.TimeLimit) else []
            e = e.env
        assert limits == [45]
    finally:
        gym.registry.pop("DREX-TestLimited-v0", None)


def test_force_replaces_only_a_model_folder(demos, tmp_path, monkeypatch):
    """--force replaces the folder whole, so it refuses, before any work, a folder that
    holds the demos, a folder of other files, and the working folder."""
    held = tmp_path / "od"
    held.mkdir()
    demos.save(held / "demos.npz")
    (held / "card.json").write_text("{}")
    with pytest.raises(ValueError, match=r"`out_dir` .*od' holds the demos being fit"):
        gym_drex.fit(held / "demos.npz", out_dir=held, force=True, config=tiny_config())
    assert (held / "demos.npz").is_file()
    other = tmp_path / "notes"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    with pytest.raises(FileExistsError, match=r"should be a new folder or a model folder"):
        gym_drex.fit(demos, out_dir=other, force=True, config=tiny_config())
    monkeypatch.chdir(other)
    with pytest.raises(ValueError, match=r"the working folder or one above it"):
        gym_drex.fit(demos, out_dir=".", force=True, config=tiny_config())
    assert (other / "notes.txt").is_file()


def test_a_bad_model_id_is_refused_before_any_work(demos, tmp_path):
    with pytest.raises(ValueError, match=r"`model_id` should look like .* "
                                         r"Received 'My Reward'"):
        gym_drex.fit(demos, model_id="My Reward", out_dir=tmp_path / "m", config=tiny_config())
    assert not (tmp_path / "m").exists()


def test_require_torch_names_the_extra(monkeypatch):
    import importlib.util

    from gym_drex.fit import require_torch

    real = importlib.util.find_spec
    def find_spec(name, *args):
        return None if name == "onnx" else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    with pytest.raises(ImportError, match=r"needs onnx: pip install 'gym-drex\[train\]'"):
        require_torch()


def test_wrong_argument_types_are_named_before_any_work(demos, tmp_path):
    with pytest.raises(TypeError, match=r"`config` should be a FitConfig .* str: 'improved'"):
        gym_drex.fit(demos, config="improved", out_dir=tmp_path / "m")
    with pytest.raises(TypeError, match=r"`demos` should be Demonstrations or .* Received int"):
        gym_drex.fit(3, config=tiny_config())
    assert not (tmp_path / "m").exists()


class _MultiDiscretePendulum(gym.Wrapper):
    def __init__(self):
        super().__init__(gym.make("Pendulum-v1"))
        self.action_space = gym.spaces.MultiDiscrete([3, 3])


def test_env_errors_are_named_before_any_work(demos, tmp_path):
    with pytest.raises(ValueError, match=r"`env_kwargs` \{'gravity_typo': 9\} should be "
                                         r"keyword arguments Pendulum-v1 takes"):
        gym_drex.fit(demos, env_kwargs={"gravity_typo": 9}, config=tiny_config())
    gym.register("DrexTestMultiDiscrete-v0", entry_point=_MultiDiscretePendulum)
    try:
        with pytest.raises(ValueError, match=r"should have a Box or Discrete action space"):
            gym_drex.fit(demos, env_id="DrexTestMultiDiscrete-v0", config=tiny_config())
    finally:
        gym.registry.pop("DrexTestMultiDiscrete-v0", None)


def test_default_model_id():
    assert pipeline.default_model_id("HalfCheetah-v5") == "DREX-HalfCheetah-v0"
    assert pipeline.default_model_id("pkg.mod:ns/Thing-v12") == "DREX-Thing-v0"


def test_fit_without_held_out_rollouts(demos, tmp_path):
    """``eval_rollouts_per_level=0`` (allowed by FitConfig) skips the held-out check:
    the report says so with nulls, and the card and report stay strict JSON."""
    import json

    res = gym_drex.fit(demos, config=tiny_config(eval_rollouts_per_level=0),
                       out_dir=tmp_path / "m")  # fmt: skip
    held = res.report["held_out"]
    assert held["n_trajectories"] == 0
    for name in ("card.json", "report.json"):
        json.loads((tmp_path / "m" / name).read_text(),
                   parse_constant=lambda c, n=name: pytest.fail(f"{n} holds {c}"))  # fmt: skip
