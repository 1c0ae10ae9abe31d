"""End-to-end fits on tiny configs (seconds each) and the pipeline's guarantees."""

import dataclasses
import json
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from fit_helpers import pendulum_demos, tiny_config

import gym_drex
from gym_drex import FitConfig, RewardModel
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


@pytest.mark.parametrize(
    "preset", ["improved", "drex", "improved+still_pose", "improved+n_fits", "improved+fit_tries"]
)
def test_ground_truth_reward_is_never_used(demos, preset):
    """Fitting where every env reward, and every demo reward, is replaced by noise gives
    the same reward as fitting on the real rewards: the ONNX graphs are identical but for
    the env id in their metadata."""
    import dataclasses

    import drex_test_envs  # noqa: F401  (registers DrexTestNoisyPendulum-v0)

    name, _, extra = preset.partition("+")
    knobs = {"still_pose": {"still_pose_level": 0.5}, "n_fits": {"n_fits": 2},
             "fit_tries": {"fit_tries": 2}}.get(extra, {})  # fmt: skip
    cfg = FitConfig.from_dict({**tiny_config().to_dict(), **_preset_fields(name), **knobs})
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
    if "tries" in clean.report:  # every try scored alike: the choice reads no env reward
        seen = [[(t["seed"], t["idle_ratio"]) for t in f.report["tries"]["tried"]]
                for f in (clean, noisy)]  # fmt: skip
        assert seen[0] == seen[1] and len(seen[0]) == 2


def test_n_fits_exports_the_mean_of_the_fits_made_apart(demos, tmp_path):
    """``n_fits``: fit k is the single fit at seed + 1000 k (fit 0 is ``seed``'s), and
    the exported reward is the mean of theirs, offsets included. Linear nets, so the
    runtime folds the averaged graph into its numpy backend."""
    cfg = tiny_config(reward_hidden=(), seed=2)
    apart = [gym_drex.fit(demos, config=dataclasses.replace(cfg, seed=s)) for s in (2, 1002)]
    both = gym_drex.fit(demos, config=dataclasses.replace(cfg, n_fits=2), out_dir=tmp_path / "m")
    assert cfg.fit_seeds == [2] and dataclasses.replace(cfg, n_fits=2).fit_seeds == [2, 1002]
    want = (apart[0].predict(FIXED) + apart[1].predict(FIXED)) / 2
    np.testing.assert_allclose(both.predict(FIXED), want, atol=1e-6)
    model = RewardModel.load(both.out_dir)
    assert model.backend == "numpy"
    np.testing.assert_allclose(model(FIXED), want, atol=1e-5)
    r = both.report
    assert [f["seed"] for f in r["fits"]] == [2, 1002]
    for f, a in zip(r["fits"], apart, strict=True):  # each fit's own figures, as made apart
        for key in ("bc", "pairs", "pair_accuracy", "reward", "offset"):
            assert f[key] == a.report[key]
    assert r["held_out"]["n_trajectories"] == 2 * apart[0].report["held_out"]["n_trajectories"]
    assert r["pairs"]["train"] == 2 * apart[0].report["pairs"]["train"]
    assert r["offset"] == {"rule": "mean", "value": pytest.approx(
        np.mean([a.report["offset"]["value"] for a in apart]))}  # fmt: skip
    assert r["reward_offset"] == both.card["reward_offset"] == r["offset"]["value"]
    assert 0 <= both.card["metrics"]["pair_accuracy"] <= 1 and r["reward"]["val_loss"] is None
    assert both.card["fit_config"]["n_fits"] == 2 and both.card["seed"] == 2
    assert "fits" not in apart[0].report  # a single fit's report is as it was


def test_fit_tries_keeps_the_try_that_pays_least_for_the_reset_pose(demos, tmp_path):
    """``fit_tries``: try k is the single fit at seed + 1000 k; the exported reward is
    the try with the lowest idle ratio, every ratio taken at the reset seed ``seed``."""
    cfg = tiny_config(reward_hidden=(), seed=2)
    tried = gym_drex.fit(demos, config=dataclasses.replace(cfg, fit_tries=3),
                         out_dir=tmp_path / "m")  # fmt: skip
    assert dataclasses.replace(cfg, fit_tries=3).try_seeds == [2, 1002, 2002]
    rows = tried.report["tries"]["tried"]
    assert [r["seed"] for r in rows] == [2, 1002, 2002]
    env = gym.make("Pendulum-v1")
    ratios = []
    for row in rows:  # each try is the single fit made apart; its ratio at reset seed 2
        apart = gym_drex.fit(demos, config=dataclasses.replace(cfg, seed=row["seed"]))
        demo_obs, _ = demos.scored_steps()
        want = pipeline.idle_scores(lambda o, a, f=apart: f.predict(o), env, demo_obs, seed=2)
        assert row["idle_ratio"] == pytest.approx(want["ratio"], rel=1e-5)
        assert row["pair_accuracy"] == apart.report["pair_accuracy"]["val"]
        ratios.append((row["idle_ratio"], row["seed"], apart))
    best = min(ratios, key=lambda t: t[0])
    assert len({r for r, _, _ in ratios}) == 3  # the choice is not a tie here
    assert tried.report["tries"]["kept_seed"] == best[1]
    np.testing.assert_array_equal(tried.predict(FIXED), best[2].predict(FIXED))
    assert tried.report["idle"]["ratio"] == pytest.approx(best[0])
    assert tried.card["seed"] == 2 and tried.card["fit_config"]["fit_tries"] == 3
    # the report's times are what all three tries cost, not the kept one's alone
    spent = sum(r["time_s"] for r in rows)
    times = tried.report["times_s"]
    assert times["bc"] + times["rollouts"] + times["reward"] == pytest.approx(spent, abs=0.01)
    assert "tries" not in best[2].report  # a single fit's report is as it was


@pytest.mark.parametrize(
    "ratios, kept",
    [((None, 0.9, 0.95), 1002),  # a try without a ratio never beats one with a ratio
     ((float("nan"), 0.9, 0.5), 2002),  # a NaN ratio counts as none
     ((0.7, 0.7, 0.7), 2),  # ties keep the earlier try
     ((0.9, -0.2, 0.1), 1002)],  # the lowest, negative included
)  # fmt: skip
def test_fit_tries_ranks_the_ratios(demos, monkeypatch, ratios, kept):
    seq = iter(ratios)
    monkeypatch.setattr(pipeline, "_idle", lambda *a, **k: {"ratio": next(seq)})
    cfg = tiny_config(reward_hidden=(), seed=2, bc_max_epochs=1)
    tried = pipeline._try_fits(demos, "Pendulum-v1", {}, dataclasses.replace(cfg, fit_tries=3),
                               *_spaces(), pipeline._Progress(False))[1]  # fmt: skip
    assert tried["kept_seed"] == kept
    assert [t["idle_ratio"] for t in tried["tried"]] == [
        None if r is None or r != r else r for r in ratios]


def _spaces():
    env = gym.make("Pendulum-v1")
    return env.observation_space, env.action_space


def test_fit_tries_without_a_ratio_keeps_the_first_and_warns(demos, monkeypatch):
    """Where no try has an idle ratio (the demos score <= 0), the first try is kept."""
    monkeypatch.setattr(pipeline, "_idle", lambda *a, **k: {"ratio": None})
    cfg = tiny_config(reward_hidden=(), seed=2)
    with pytest.warns(UserWarning, match="no try has an idle ratio"):
        tried = gym_drex.fit(demos, config=dataclasses.replace(cfg, fit_tries=2))
    first = gym_drex.fit(demos, config=cfg)
    assert tried.report["tries"]["kept_seed"] == 2
    np.testing.assert_array_equal(tried.predict(FIXED), first.predict(FIXED))


def test_fit_tries_needs_box_actions(tmp_path):
    """Discrete actions have no idle ratio: fit_tries fails before any fit runs."""
    from gym_drex.demos import Demonstrations

    rng = np.random.default_rng(0)
    demos = Demonstrations(obs=rng.normal(size=(22, 4)).astype(np.float32),
                           acts=rng.integers(0, 2, size=20), lengths=np.array([10, 10]),
                           env_id="CartPole-v1")  # fmt: skip
    with pytest.raises(ValueError, match="`fit_tries` 2 .*Discrete actions"):
        gym_drex.fit(demos, config=tiny_config(fit_tries=2))


def _graph(data: bytes) -> bytes:
    import onnx

    proto = onnx.load_from_string(data)
    del proto.metadata_props[:]
    return proto.SerializeToString()


def test_still_pose_ranks_the_reset_pose_held_still_at_its_level(demos, monkeypatch):
    """``still_pose_level``: rollouts_per_level more rollouts in the bank, each one reset
    observation repeated with zero actions, at that noise level; pairs rank them against
    the noisy rollouts (and one of them gives validation pairs only)."""
    seen = {}
    real = pipeline.train_reward

    def spy(bank, train_pairs, val_pairs, **kw):
        seen.update(bank=bank, train=train_pairs, val=val_pairs)
        return real(bank, train_pairs, val_pairs, **kw)

    monkeypatch.setattr(pipeline, "train_reward", spy)
    cfg = tiny_config(still_pose_level=0.5)  # levels 0, 0.317, 0.633, 0.95; margin 0.3
    result = gym_drex.fit(demos, config=cfg)
    bank, n = seen["bank"], cfg.rollouts_per_level
    assert len(bank.levels) == (cfg.noise_levels + 1) * n
    still = np.flatnonzero(bank.levels == 0.5)
    assert still.tolist() == list(range(cfg.noise_levels * n, (cfg.noise_levels + 1) * n))
    env = gym.make("Pendulum-v1")
    for k, row in enumerate(still):
        obs0, _ = env.reset(seed=cfg.seed * 1_000_003 + 900_000 + k)
        np.testing.assert_allclose(bank.obs[row, : cfg.horizon], np.tile(obs0, (cfg.horizon, 1)))
    p = seen["train"]
    preferred_over_still = bank.levels[p.ri[np.isin(p.rj, still)]]
    below_still = bank.levels[p.rj[np.isin(p.ri, still)]]
    assert len(preferred_over_still) and set(preferred_over_still) == {0.0}  # 0.5 - 0.3
    assert len(below_still) and set(below_still) == {0.95}
    val_rows = set(seen["val"].ri) | set(seen["val"].rj)
    assert still[-1] in val_rows and not ({still[-1]} & (set(p.ri) | set(p.rj)))
    assert result.card["fit_config"]["still_pose_level"] == 0.5
    with pytest.raises(ValueError, match="`still_pose_level` should be None or in"):
        tiny_config(still_pose_level=0.1)


def test_validation_pairs_use_rollouts_training_pairs_do_not(demos, monkeypatch):
    seen = {}
    real = pipeline.train_reward

    def spy(bank, train_pairs, val_pairs, **kw):
        seen["train"] = set(train_pairs.ri) | set(train_pairs.rj)
        seen["val"] = set(val_pairs.ri) | set(val_pairs.rj)
        return real(bank, train_pairs, val_pairs, **kw)

    monkeypatch.setattr(pipeline, "train_reward", spy)
    gym_drex.fit(demos, config=tiny_config())
    assert seen["val"] and seen["train"] and not (seen["train"] & seen["val"])


@pytest.mark.parametrize("preset", ["improved", "drex"])
@pytest.mark.parametrize("noise", ["epsilon", "gaussian", "ou"])
def test_presets_and_noise_types_run(demos, preset, noise):
    knobs = {**tiny_config().to_dict(), **_preset_fields(preset), "noise": noise}
    cfg = FitConfig.from_dict(knobs)
    res = gym_drex.fit(demos, config=cfg)
    assert res.reward is not None and len(res.reward.nets) == cfg.ensemble_size
    assert np.all(np.isfinite(res.predict(FIXED)))
    r = res.predict(FIXED * 100)
    if cfg.output == "tanh":  # tanh, shifted by +1 to be non-negative
        assert np.all((r >= 0) & (r <= 2))
    else:
        assert res.report["reward_offset"] == 0.0  # the baseline keeps the raw output


def _preset_fields(preset):
    """The knobs that define a preset win over tiny_config's copies of the defaults."""
    return {k: v for k, v in FitConfig.preset(preset).to_dict().items()
            if k in ("gamma", "eta", "clip", "fixed_horizon", "ensemble_size",
                     "normalize_input", "output", "nonnegative", "short_rollouts",
                     "pairs_per_net", "reward_weight_decay", "decay_biases")}  # fmt: skip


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
    with pytest.raises(ValueError, match=r"`model_id` \(--model-id\) should look like .* "
                                         r"Received 'My Reward'"):
        gym_drex.fit(demos, model_id="My Reward", out_dir=tmp_path / "m", config=tiny_config())
    assert not (tmp_path / "m").exists()


def _cartpole_demos():
    """Random-action CartPole episodes: its rollouts fall within a few dozen steps."""
    from gym_drex.sources import record

    g = np.random.default_rng(0)
    return record("CartPole-v1", lambda obs: int(g.integers(2)), n_episodes=4)


def test_the_released_drex_knobs_each_change_the_baseline_fit(monkeypatch):
    demos = _cartpole_demos()
    draws = []
    real_sample = pipeline.sample_pairs

    def counted(*args, **kw):
        draws.append(kw["short"])
        return real_sample(*args, **kw)

    monkeypatch.setattr(pipeline, "sample_pairs", counted)
    small = dict(noise_levels=4, rollouts_per_level=3, eval_rollouts_per_level=1,
                 horizon=200, snippet_length=11, n_pairs=200, n_val_pairs=50,
                 reward_hidden=(16,), bc_hidden=(16,), bc_max_epochs=5,
                 reward_max_epochs=2, ensemble_size=2)  # fmt: skip
    # The baseline preset before it took the three knobs: each one changes its fit.
    base = FitConfig.drex(**small, short_rollouts="drop", pairs_per_net=False,
                          reward_weight_decay=1e-4, decay_biases=True)  # fmt: skip

    def fitted(**kw):
        res = gym_drex.fit(demos, config=dataclasses.replace(base, **kw))
        return res.card["sha256"], res.report

    plain, plain_report = fitted()
    whole, whole_report = fitted(short_rollouts="whole")
    assert whole != plain  # CartPole's short rollouts now enter the pairs
    assert draws == ["drop", "drop", "whole", "whole"]  # train and validation pairs
    per_net, per_net_report = fitted(pairs_per_net=True)
    assert len(draws) == 7  # train, validation, and a train set for the second net
    assert per_net != plain and per_net_report["pairs"]["train"] == 2 * base.n_pairs
    assert plain_report["pairs"]["train"] == base.n_pairs
    no_bias_decay, _ = fitted(decay_biases=False, reward_weight_decay=0.02)
    assert no_bias_decay not in (plain, fitted(reward_weight_decay=0.02)[0])
    assert fitted()[0] == plain  # a refit is the same fit
    # The preset now is the earlier one with all three.
    now = gym_drex.fit(demos, config=FitConfig.drex(**small)).card["sha256"]
    assert now == fitted(short_rollouts="whole", pairs_per_net=True,
                         reward_weight_decay=0.02, decay_biases=False)[0]  # fmt: skip
    with pytest.raises(ValueError, match="`short_rollouts` should be 'drop' or 'whole'"):
        tiny_config(short_rollouts="all")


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


def test_cli_misspelt_env_is_a_one_line_error(demos, tmp_path, capsys):
    from gym_drex.cli import main

    path = tmp_path / "demos.npz"
    demos.save(path)
    assert main(["fit", str(path), "-o", str(tmp_path / "o"), "--env", "Pendulm-v1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("gym-drex fit: error:") and "Pendulum" in err


@pytest.mark.parametrize("flag, value, want", [
    ("--clip", "abc", "`--clip` should be float or none. Received 'abc'"),
    ("--reward-hidden", "2,x", "`--reward-hidden` should be comma-separated integers"),
])  # fmt: skip
def test_cli_knob_values_name_the_flag(tmp_path, capsys, flag, value, want):
    from gym_drex.cli import main

    with pytest.raises(SystemExit):  # argparse refuses the value before any work
        main(["fit", "d.npz", "-o", str(tmp_path / "o"), flag, value])
    assert want in capsys.readouterr().err


def test_cli_fit_prints_the_tries(demos, tmp_path, capsys):
    """`gym-drex fit --fit-tries 2` names each try's seed and ratio, and the one kept."""
    from gym_drex.cli import main

    path = tmp_path / "demos.npz"
    demos.save(path)
    cfg = tiny_config()
    args = ["fit", str(path), "-o", str(tmp_path / "o"), "--fit-tries", "2", "--seed", "3",
            "--noise-levels", str(cfg.noise_levels), "--rollouts-per-level", "2",
            "--eval-rollouts-per-level", "1", "--horizon", "40", "--snippet-length", "10",
            "--n-pairs", "50", "--n-val-pairs", "10", "--reward-hidden", "",
            "--bc-hidden", "8", "--bc-max-epochs", "2", "--reward-max-epochs", "1"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    tried = report["tries"]["tried"]
    assert [t["seed"] for t in tried] == [3, 1003]
    assert (f"fits tried (idle ratio): seed 3: {tried[0]['idle_ratio']:.2f}x, seed 1003: "
            f"{tried[1]['idle_ratio']:.2f}x; kept seed {report['tries']['kept_seed']}") in out


def test_cli_fit_end_to_end(demos, tmp_path):
    """`gym-drex fit` as a user runs it, with a custom env module, in a subprocess."""
    path = tmp_path / "demos.npz"
    demos.save(path)
    out = tmp_path / "cli-model"
    cfg = tiny_config()
    cmd = [sys.executable, "-m", "gym_drex", "fit", str(path), "-o", str(out),
           "--env", "DrexTestNoisyPendulum-v0", "--env-module", "drex_test_envs",
           "--noise", "gaussian", "--seed", "2", "--noise-levels", str(cfg.noise_levels),
           "--rollouts-per-level", "3", "--eval-rollouts-per-level", "1", "--horizon", "60",
           "--snippet-length", "20", "--n-pairs", "200", "--n-val-pairs", "50",
           "--reward-hidden", "32,32", "--bc-hidden", "32,32", "--bc-max-epochs", "20",
           "--reward-max-epochs", "2"]  # fmt: skip
    env = {"PYTHONPATH": str(Path(__file__).parent), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "pair accuracy" in proc.stdout and str(out) in proc.stdout
    assert "doing nothing: the reset pose held scores" in proc.stdout
    card = json.loads((out / "card.json").read_text())
    assert card["fit_config"]["noise"] == "gaussian" and card["seed"] == 2
    assert card["env_id"] == "DrexTestNoisyPendulum-v0"
    assert "gym-drex fit" in card["command"]
    again = subprocess.run(cmd + ["--quiet"], capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 1 and "--force" in again.stderr and again.stdout == ""


def test_absorbing_offset_zeroes_the_states_after_termination(monkeypatch):
    """Hopper's fixed-horizon rollouts run past the fall: with the improved preset the
    states after each rollout's would-be termination score 0 on average, so a
    terminating env pays PPO for surviving only where standing up beats lying down."""
    env = gym.make("Hopper-v5")
    eps = []
    for i in range(2):
        o, _ = env.reset(seed=i)
        obs, acts, rews = [o], [], []
        for _ in range(40):
            a = np.zeros(3, np.float32)
            o, r, *_ = env.step(a)
            obs.append(o), acts.append(a), rews.append(r)
        eps.append({"obs": np.array(obs), "acts": np.array(acts), "rews": np.array(rews)})
    demos = gym_drex.Demonstrations.from_episodes("Hopper-v5", eps)
    seen = []
    real = pipeline.collect_rollouts
    monkeypatch.setattr(pipeline, "collect_rollouts",
                        lambda *a, **kw: seen.append(real(*a, **kw)) or seen[-1])  # fmt: skip
    cfg = tiny_config(horizon=150, reward_hidden=(), max_noise=0.9, noise_margin=0.3)
    res = gym_drex.fit(demos, config=cfg)
    train = seen[0]
    after = np.concatenate([r.obs[r.ended + 1 :] for r in train if r.ended is not None])
    assert res.report["rollout_lengths"]["ended"] == sum(r.ended is not None for r in train) > 0
    assert res.report["config"]["offset"] == "absorbing"
    assert abs(float(res.predict(after).mean())) < 1e-5
    assert res.report["reward_offset"] != 1.0
    # The same demos with the floor rule: tanh + 1.
    floor = gym_drex.fit(demos, config=dataclasses.replace(cfg, offset="floor"))
    assert floor.report["reward_offset"] == 1.0
    np.testing.assert_allclose(floor.predict(after) - 1.0, res.predict(after)
                               - res.report["reward_offset"], atol=1e-6)  # fmt: skip
    # And with "lifted": the same net, its constant between the absorbing one and +1,
    # and what a starting policy sees scoring at least the margin.
    lifted = gym_drex.fit(demos, config=dataclasses.replace(cfg, offset="lifted"))
    info = lifted.report["offset"]
    assert lifted.report["config"]["offset"] == "lifted" and info["rule"] in ("absorbing", "lifted")
    assert res.report["reward_offset"] <= lifted.report["reward_offset"] <= 1.0
    unshifted = lifted.predict(after) - lifted.report["reward_offset"]
    np.testing.assert_allclose(unshifted, res.predict(after) - res.report["reward_offset"],
                               atol=1e-6)  # fmt: skip
    if info["rule"] == "lifted" and lifted.report["reward_offset"] < 1.0:
        assert info["start"] >= info["least"] - 1e-9


def _offset_case(after_value: float, noisy: tuple[float, float] = (0.2, 0.2)):
    """Two rollouts of R(s') = s'[0]: before each one's termination at step 2 the
    states score 0.5 (level 0) and ``noisy`` (level 0.9); after it, ``after_value``."""
    import torch

    from gym_drex.fit.preferences import SnippetBank
    from gym_drex.fit.reward_net import RewardEnsemble, RewardNet
    from gym_drex.fit.rollouts import Rollout

    net = RewardNet(1, hidden=(), output="linear")
    with torch.no_grad():
        net.net[0].weight.fill_(1.0), net.net[0].bias.fill_(0.0)
    rollouts = []
    for level, (a, b) in ((0.0, (0.5, 0.5)), (0.9, noisy)):
        obs = np.array([[0.0], [a], [b], [after_value], [after_value]], np.float32)
        rollouts.append(Rollout(obs, np.zeros((4, 1)), np.zeros(4), level, 4, ended=2))
    return RewardEnsemble([net]), SnippetBank(rollouts), rollouts


def test_absorbing_offset_is_minus_the_mean_after_termination():
    reward, bank, rollouts = _offset_case(after_value=0.1)
    info = pipeline._offset(reward, bank, "linear", "absorbing", rollouts)
    assert info["rule"] == "absorbing" and info["value"] == pytest.approx(-0.1)
    # the noisier rollout scores 0.2 - 0.1 a step before its termination: ending costs
    assert info["noisier_half_before_termination"] == pytest.approx(0.1)


def test_absorbing_offset_falls_back_where_ending_an_episode_would_pay():
    """If the noisier rollouts score below their post-termination states, a poor policy
    gains by ending episodes (PPO on Walker2d fell at once): the floor rule instead."""
    reward, bank, rollouts = _offset_case(after_value=0.3)
    with pytest.warns(UserWarning, match="ending an episode would pay: using offset='floor'"):
        info = pipeline._offset(reward, bank, "linear", "absorbing", rollouts)
    assert info["rule"] == "floor" and info["value"] == pytest.approx(-0.2)  # minus the min
    assert info["noisier_half_before_termination"] == pytest.approx(-0.1)
    with pytest.warns(UserWarning, match="using offset='floor'"):
        assert pipeline._offset(reward, bank, "tanh", "absorbing", rollouts)["value"] == 1.0


def test_lifted_offset_raises_the_constant_only_as_far_as_the_guard_needs(recwarn):
    """Offset "lifted" where the absorbing guard fires: not +1 but the absorbing
    constant raised until the noisier rollout scores LIFT_MARGIN of its std a step."""
    reward, bank, rollouts = _offset_case(after_value=0.3, noisy=(0.1, 0.3))
    info = pipeline._offset(reward, bank, "tanh", "lifted", rollouts)
    least = pipeline.LIFT_MARGIN * 0.1  # the noisy rollout's rewards: mean 0.2, std 0.1
    assert info["rule"] == "lifted" and info["value"] == pytest.approx(-0.2 + least)
    assert info["absorbing"] == pytest.approx(-0.3) and info["guard"] == pytest.approx(-0.1)
    assert info["noisier_half_before_termination"] == pytest.approx(least)
    assert info["start"] is None and info["floor"] == 1.0
    assert not [w for w in recwarn if "offset" in str(w.message)]  # no fallback, no warning
    # A linear net's floor, minus the smallest reward on the rollouts (0.1), caps it.
    linear = pipeline._offset(reward, bank, "linear", "lifted", rollouts)
    assert linear["value"] == pytest.approx(-0.2 + least) and linear["floor"] == pytest.approx(-0.1)
    capped = pipeline._offset(reward, bank, "linear", "lifted", rollouts, start=-5.0)
    assert capped["value"] == pytest.approx(-0.1)


def test_lifted_offset_keeps_an_absorbing_constant_that_passes_both_tests():
    reward, bank, rollouts = _offset_case(after_value=0.1, noisy=(0.1, 0.3))
    absorbing = pipeline._offset(reward, bank, "tanh", "absorbing", rollouts)
    for start in (None, 0.5):  # 0.5 - 0.1: the start states already score the margin
        kept = pipeline._offset(reward, bank, "tanh", "lifted", rollouts, start=start)
        assert kept["rule"] == "absorbing" and kept["value"] == absorbing["value"]


def test_lifted_offset_lifts_the_constant_for_a_starting_policy():
    """A starting policy's states (raw score ``start``) are lifted to the margin, and
    the constant never goes above the floor."""
    reward, bank, rollouts = _offset_case(after_value=0.1, noisy=(0.1, 0.3))
    least = pipeline.LIFT_MARGIN * 0.1
    info = pipeline._offset(reward, bank, "tanh", "lifted", rollouts, start=-0.5)
    assert info["rule"] == "lifted" and info["value"] == pytest.approx(0.5 + least)
    assert info["start"] == pytest.approx(least) and info["absorbing"] == pytest.approx(-0.1)
    high = pipeline._offset(reward, bank, "tanh", "lifted", rollouts, start=-5.0)
    assert high["value"] == 1.0 and high["start"] == pytest.approx(-4.0)  # capped at +1


def test_lifted_offset_without_noisier_steps_before_termination_falls_back():
    """Where the noisier rollouts end at once there is nothing to lift by: the floor,
    warned, as with "absorbing" (not a NaN constant)."""
    reward, bank, rollouts = _offset_case(after_value=0.1)
    rollouts[1] = dataclasses.replace(rollouts[1], ended=0)
    for rule in ("lifted", "absorbing"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no mean of an empty slice
            with pytest.warns(UserWarning, match=f"`offset` '{rule}': the noisier half of "
                                                 "the rollouts ends before any step"):  # fmt: skip
                info = pipeline._offset(reward, bank, "tanh", rule, rollouts, start=0.0)
        assert info == {"rule": "floor", "value": 1.0}


def test_start_score_is_the_lower_of_the_reset_pose_and_zero_actions():
    """What the lift reads: the raw reward (no offset) of the reset pose held and the
    zero-action rollout, the lower of the two; None without a Box action space."""
    import torch

    from gym_drex.fit.report import idle_scores
    from gym_drex.fit.reward_net import RewardEnsemble, RewardNet

    net = RewardNet(3, hidden=(), output="linear")  # Pendulum: R = cos(angle) - 2
    with torch.no_grad():
        net.net[0].weight.copy_(torch.tensor([[1.0, 0.0, 0.0]])), net.net[0].bias.fill_(-2.0)
    reward = RewardEnsemble([net], offset=7.0)  # the offset is not read
    env = gym.make("Pendulum-v1")
    got = pipeline._start_score(reward, "Pendulum-v1", {}, env.observation_space, False)
    idle = idle_scores(lambda o, a: o[:, 0] - 2.0, env, np.zeros((1, 3), np.float32), seed=0)
    assert got == pytest.approx(min(idle["reset_pose"], idle["zero_action"]), abs=1e-6)
    env.close()
    cart = gym.make("CartPole-v1")
    two = RewardEnsemble([RewardNet(4, hidden=(), output="linear")])
    assert pipeline._start_score(two, "CartPole-v1", {}, cart.observation_space, False) is None
    cart.close()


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


def test_fit_routes_mujoco_warnings(demos, monkeypatch):
    """Inside a fit, MuJoCo's C warnings go through Python's warnings (see _mujoco)."""
    import mujoco

    seen = []
    real = pipeline.collect_rollouts

    def spy(*a, **kw):
        seen.append(mujoco.get_mju_user_warning())
        return real(*a, **kw)

    monkeypatch.setattr(pipeline, "collect_rollouts", spy)
    gym_drex.fit(demos, config=tiny_config())
    assert seen and all(h is not None for h in seen) and mujoco.get_mju_user_warning() is None
