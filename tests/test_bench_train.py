"""Tests of gym_drex/bench/train.py (with target.py, scoring.py and policy_files.py) and
the ``train`` verb, on tiny PPO budgets."""

import json
import warnings

import numpy as np
import pytest
from fit_helpers import pendulum_demos, tiny_config

import gym_drex
from gym_drex.bench import scoring
from gym_drex.bench import train as train_mod
from gym_drex.bench.target import check_eval_env
from gym_drex.bench.train import (
    evaluate_policy,
    load_trained_policy,
    policy_paths,
    resolve_target,
    train_policy,
)
from gym_drex.cli import build_parser, main

pytest.importorskip("stable_baselines3")

#: A 128-step PPO run: SB3's defaults plus VecNormalize, two small updates.
TINY_PPO = dict(ppo="sb3", ppo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1})


@pytest.fixture(scope="module")
def pendulum_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "pendulum"
    with warnings.catch_warnings():  # a tiny fit may pay for doing nothing: warned
        warnings.simplefilter("ignore")
        gym_drex.fit(pendulum_demos(), config=tiny_config(), out_dir=out)
    return out


@pytest.fixture
def checks_every_64(monkeypatch):
    """Selection checks every 64 steps on 2 episodes, rescored on 3 (in this process)."""
    monkeypatch.setattr(scoring, "SELECT_EVERY", 64)
    monkeypatch.setattr(scoring, "SELECT_EPISODES", 2)
    monkeypatch.setattr(scoring, "RESCORE_EPISODES", 3)


# --------------------------------------------------------------------------- targets
def test_resolve_target(pendulum_model):
    assert resolve_target("Pendulum-v1").variant == "oracle"
    t = resolve_target(str(pendulum_model))
    assert (t.variant, t.base_env_id, t.registered) == ("learned", "Pendulum-v1", False)
    t = resolve_target("DREX-HalfCheetah-v0")
    assert t.registered and t.base_env_id == "HalfCheetah-v5"


def test_resolve_target_errors_name_the_argument(tmp_path):
    with pytest.raises(ValueError, match=r"`target` should be a model folder .* Received "
                                         r"'.*no-such-model': no such file"):  # fmt: skip
        resolve_target(str(tmp_path / "no-such-model"))
    with pytest.raises(ValueError, match="`env` applies to a model folder"):
        resolve_target("DREX-Hopper-v0", env="Walker2d-v5")
    with pytest.raises(TypeError, match=r"`target` should be a Target, e.g. "
                                        r"resolve_target\('Pendulum-v1'\)"):  # fmt: skip
        train_policy("Pendulum-v1", timesteps=64)


def test_env_kwargs_the_standard_env_cannot_evaluate_are_refused_before_training():
    """The policy is scored on the standard env: kwargs that change its observation are
    refused up front; kwargs that keep the spaces (a cost weight) pass."""
    wide = resolve_target("HalfCheetah-v5",
                          env_kwargs={"exclude_current_positions_from_observation": False})
    with pytest.raises(ValueError, match=r"`env_kwargs` .* make the observation_space of the "
                                         r"env PPO trains in .* evaluated on the standard "
                                         r"HalfCheetah-v5"):
        train_policy(wide, timesteps=64)
    check_eval_env(resolve_target("HalfCheetah-v5", env_kwargs={"ctrl_cost_weight": 0.0}))


def test_a_registered_model_whose_card_widens_the_obs_is_refused(model_store):
    """The card's env_kwargs reach a DREX id through its registration, not through
    Target.env_kwargs: the check still sees them."""
    model_store.add("wide", model_id="DREX-TestWide-v0", obs_dim=18,
                    env_kwargs={"exclude_current_positions_from_observation": False})
    model_store.register()
    with pytest.raises(ValueError, match=r"exclude_current_positions_from_observation.*"
                                         r"evaluated on the standard HalfCheetah-v5"):
        train_policy(resolve_target("DREX-TestWide-v0"), timesteps=64)


def test_arguments_are_checked():
    t = resolve_target("Pendulum-v1")
    for name in ("timesteps", "eval_episodes", "ppo_tries", "workers"):
        for bad in (0, 1.5, True, "10"):
            with pytest.raises(ValueError, match=f"`{name}` should be a positive integer. "
                                                 f"Received {bad!r}"):  # fmt: skip
                train_policy(t, **{"timesteps": 64, name: bad})
    with pytest.raises(TypeError, match=r"`env_modules` should be a list .* pass \['my_envs'\]"):
        train_policy(t, timesteps=64, ppo_tries=2, env_modules="my_envs")
    with pytest.raises(ValueError, match=r"`ppo_kwargs` should name arguments"):
        train_policy(t, timesteps=64, ppo_kwargs={"gama": 0.9})


# --------------------------------------------------------------------------- one run
def test_train_policy_record(pendulum_model, tmp_path):
    out = tmp_path / "rec.json"
    rec = train_policy(resolve_target(str(pendulum_model)), timesteps=128, eval_episodes=2,
                       out=out, **TINY_PPO)  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(json.dumps(rec))
    ev = rec["eval"]
    assert ev["episodes"] == 2 and len(ev["true_returns"]) == 2 and len(ev["learned_returns"]) == 2
    assert rec["variant"] == "learned" and rec["ppo"]["overrides"]["n_steps"] == 64
    assert rec["reward_card"]["id"] == "DREX-Pendulum-v0" and rec["reward_card"]["fit_config"]
    assert rec["reward_card"]["backend"] in ("numpy", "onnxruntime")
    assert "selection" not in rec and "ppo_tries" not in rec  # one run: no selection
    for k in ("gym_drex", "gymnasium", "stable_baselines3", "torch"):
        assert k in rec["versions"]


def test_vecnormalize_discounts_with_the_overridden_gamma(monkeypatch):
    import stable_baselines3.common.vec_env as vec_env

    seen = {}

    class Spy(vec_env.VecNormalize):  # a subclass: SB3 checks isinstance against it
        def __init__(self, venv, **kw):
            seen.update(kw)
            super().__init__(venv, **kw)

    monkeypatch.setattr(vec_env, "VecNormalize", Spy)
    rec = train_policy(resolve_target("Pendulum-v1"), timesteps=64, eval_episodes=1,
                       ppo="sb3", ppo_kwargs={"n_steps": 64, "gamma": 0.9})  # fmt: skip
    assert seen["gamma"] == 0.9 and rec["ppo"]["overrides"]["gamma"] == 0.9


def test_train_policy_routes_mujoco_warnings(monkeypatch):
    import mujoco

    seen = []

    def spy(*a, **kw):
        seen.append(mujoco.get_mju_user_warning())
        raise KeyboardInterrupt  # stop before any training

    monkeypatch.setattr(train_mod, "ppo_hyperparams", spy)
    with pytest.raises(KeyboardInterrupt):
        train_policy(resolve_target("Pendulum-v1"), timesteps=64)
    assert seen[0] is not None and mujoco.get_mju_user_warning() is None


def test_saved_policies_replay_their_evaluations(pendulum_model, tmp_path, checks_every_64):
    # The final and the kept policy, each with its observation statistics (SB3's
    # defaults plus VecNormalize), give the record's returns again when loaded.
    rec = train_policy(resolve_target(str(pendulum_model)), timesteps=128, eval_episodes=2,
                       seed=1, ppo_tries=2, save_policy=tmp_path / "pol.zip",
                       **TINY_PPO)  # fmt: skip
    assert rec["saved"] == {k: str(v) for k, v in policy_paths(tmp_path / "pol.zip").items()}
    for name, ev in (("pol.zip", rec["eval"]), ("pol.selected.zip", rec["eval_selected"])):
        policy = load_trained_policy(tmp_path / name)
        assert policy.obs_stats is not None and policy.obs_stats["mean"].shape == (3,)
        assert evaluate_policy(policy, None, "Pendulum-v1", episodes=2, seed=10_001,
                               reward_model=str(pendulum_model)) == ev  # fmt: skip
    # The zoo's Pendulum settings do not normalise: saved over the same path, such a
    # run leaves no older statistics for its policy to be paired with.
    again = train_policy(resolve_target(str(pendulum_model)), timesteps=64, eval_episodes=1,
                         ppo_kwargs={"n_steps": 16, "batch_size": 64, "n_epochs": 1},
                         save_policy=tmp_path / "pol.zip")  # fmt: skip
    assert again["saved"] == {"final": str(tmp_path / "pol.zip")}
    assert not (tmp_path / "pol.obs_norm.npz").exists()
    assert load_trained_policy(tmp_path / "pol").obs_stats is None
    # Statistics without their arrays are refused, naming the file.
    np.savez(tmp_path / "pol.obs_norm.npz", epsilon=1e-8)
    with pytest.raises(ValueError, match=r"observation statistics .*pol\.obs_norm\.npz"):
        load_trained_policy(tmp_path / "pol.zip")


# --------------------------------------------------------------------------- PPO tries
def test_ppo_tries_keep_the_run_whose_rescore_is_best_and_read_no_true_reward(
    pendulum_model, tmp_path, checks_every_64
):
    import drex_test_envs  # noqa: F401  (DrexTestNoisyPendulum-v0: Pendulum, noise reward)

    kw = dict(timesteps=128, eval_episodes=2, seed=3, **TINY_PPO)
    target = resolve_target(str(pendulum_model))
    rec = train_policy(target, ppo_tries=2, save_policy=tmp_path / "new" / "p", **kw)
    tries, sel = rec["ppo_tries"], rec["selection"]
    assert [t["seed"] for t in tries["tried"]] == [3, 1003] and rec["seed"] == 3
    rescores = [t["rescore"] for t in tries["tried"]]
    kept = rescores.index(max(rescores))  # the first of equal best rescores
    assert tries["kept_seed"] == 3 + 1000 * kept and "rescore" in tries["rule"]
    # Checks at the rollout starts after 64 steps and after training; the kept policy
    # rescored on 3 other starts.
    assert [h["step"] for h in sel["history"]] == [64, 128] and sel["episodes"] == 2
    assert sel["rescore"]["episodes"] == 3 and sel["rescore"]["mean"] == rescores[kept]
    assert sel["env_steps"] == (2 + 2 + 3) * 200 and rec["times_s"]["selection"] > 0
    # The kept run's files, in a folder made for them; the other run's are gone.
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == [
        "p.obs_norm.npz", "p.selected.obs_norm.npz", "p.selected.zip", "p.zip"]  # fmt: skip
    assert evaluate_policy(load_trained_policy(tmp_path / "new" / "p"), None, "Pendulum-v1",
                           episodes=2, seed=10_003,
                           reward_model=str(pendulum_model)) == rec["eval"]  # fmt: skip
    # The rescore's episodes are the kept policy's on the training reward, from starts
    # seeded RESCORE_SEED + seed + episode, which no check or evaluation used.
    again = evaluate_policy(load_trained_policy(tmp_path / "new" / "p.selected.zip"), None,
                            "Pendulum-v1", episodes=3, seed=scoring.RESCORE_SEED + 3,
                            reward_model=str(pendulum_model))  # fmt: skip
    assert sel["rescore"]["returns"] == pytest.approx(again["learned_returns"], rel=1e-4)
    assert rec["times_s"]["train"] == pytest.approx(sum(t["train_s"] for t in tries["tried"]),
                                                    abs=0.05)  # fmt: skip
    # The same runs where the env's own reward is noise: the same scores and the same
    # run kept, as the choice reads only the learned reward; the true returns differ.
    noisy = train_policy(resolve_target(str(pendulum_model), env="DrexTestNoisyPendulum-v0"),
                         ppo_tries=2, **kw)["ppo_tries"]  # fmt: skip
    assert noisy["kept_seed"] == tries["kept_seed"]
    assert [t["rescore"] for t in noisy["tried"]] == rescores
    assert [t["score"] for t in noisy["tried"]] == [t["score"] for t in tries["tried"]]
    assert [t["true_mean"] for t in noisy["tried"]] != [t["true_mean"] for t in tries["tried"]]


def test_the_selection_draws_no_random_numbers(pendulum_model, checks_every_64):
    """A run with selection trains the same policy as the run without it: its final
    policy's evaluation is the single run's."""
    kw = dict(timesteps=128, eval_episodes=1, seed=5, **TINY_PPO)
    target = resolve_target(str(pendulum_model))
    plain = train_policy(target, **kw)
    tried = train_policy(target, ppo_tries=2, **kw)
    first = tried["ppo_tries"]["tried"][0]
    assert first["true_mean"] == plain["eval"]["true_mean"]


def test_ppo_tries_compare_the_rescore_not_the_kept_score(monkeypatch):
    # Made-up runs whose kept scores and rescores order them oppositely: the rescore
    # decides.
    def fake_run(*, seed, **_):
        best, again = {0: (200.0, 60.0), 1000: (150.0, 140.0)}[seed]
        sel = {"best_mean": best, "best_step": 64, "rescore": {"episodes": 1, "mean": again}}
        ev = {"true_mean": float(seed), "learned_returns": [again]}
        return {"selection": sel, "eval": ev, "eval_selected": ev,
                "times_s": {"train": 1.0, "eval": 0.1, "selection": 0.1}}  # fmt: skip

    monkeypatch.setattr(train_mod, "_train_run", fake_run)
    assert train_mod._train_tries({}, 0, 2, 1, (), None, False)["ppo_tries"]["kept_seed"] == 1000


def test_ppo_tries_in_worker_processes_match_one_after_another(pendulum_model):
    """Workers run with the package's constants (a check at the end only, at this
    budget): the same runs as one after another."""
    kw = dict(timesteps=64, eval_episodes=1, seed=0, ppo_tries=2, ppo="sb3",
              ppo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1})  # fmt: skip
    target = resolve_target(str(pendulum_model))
    a, b = train_policy(target, **kw), train_policy(target, workers=2, **kw)
    drop = ("train_s",)
    assert [{k: v for k, v in t.items() if k not in drop} for t in a["ppo_tries"]["tried"]] == [
        {k: v for k, v in t.items() if k not in drop} for t in b["ppo_tries"]["tried"]]  # fmt: skip
    assert a["eval_selected"] == b["eval_selected"]
    sel = b["selection"]
    assert (sel["every"], sel["episodes"], sel["rescore"]["episodes"]) == (50_000, 5, 10)


# --------------------------------------------------------------------------- the verb
def test_train_help_is_the_1_0_surface():
    p = build_parser()._subparsers._group_actions[0].choices["train"]
    options = sorted(o for a in p._actions for o in a.option_strings if o.startswith("--"))
    assert options == ["--env", "--env-kwargs", "--env-module", "--eval-episodes", "--help",
                       "--out", "--ppo", "--ppo-tries", "--progress", "--save-policy",
                       "--seed", "--timesteps", "--workers"]  # fmt: skip


def test_train_verb(tmp_path, capsys):
    out = tmp_path / "rec.json"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "-o", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "oracle PPO on Pendulum-v1" in text and "true return over 1 episodes" in text
    assert "settings: stable-baselines3 defaults + VecNormalize (asked for)" in text
    assert json.loads(out.read_text())["variant"] == "oracle"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--workers", "2"]) == 1
    assert "--workers 2 runs PPO runs side by side; it needs --ppo-tries 2" in (
        capsys.readouterr().err)


def test_train_verb_ppo_tries(tmp_path, capsys, monkeypatch):
    import functools

    # The verb's own run, on a 64-step PPO budget (the CLI has no PPO overrides).
    tiny = functools.partial(train_policy, ppo_kwargs=TINY_PPO["ppo_kwargs"])
    monkeypatch.setattr(train_mod, "train_policy", tiny)
    out = tmp_path / "rec.json"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "--ppo-tries", "2", "--save-policy", str(tmp_path / "pol"),
                 "-o", str(out)]) == 0  # fmt: skip
    rec = json.loads(out.read_text())
    assert [t["seed"] for t in rec["ppo_tries"]["tried"]] == [0, 1000]
    text = capsys.readouterr().out
    assert "PPO runs tried (training-reward rescore of each kept policy)" in text
    assert f"kept seed {rec['ppo_tries']['kept_seed']}" in text
    assert " s summed over the runs, settings" in text and "rescored on 10 other starts" in text
    assert f"saved {tmp_path / 'pol.zip'}\n" in text and "pol.selected.obs_norm.npz" in text


# --------------------------------------------------------------------- card settings
def test_the_card_train_settings_are_the_default_and_flags_override(pendulum_model, tmp_path):
    from gym_drex.bench.target import train_defaults

    card = json.loads((pendulum_model / "card.json").read_text())
    assert card["train"]["ppo"] == "zoo"  # Pendulum is continuing
    folder = tmp_path / "m"
    folder.mkdir()
    for f in pendulum_model.iterdir():
        (folder / f.name).write_bytes(f.read_bytes())
    card["train"] = {**card["train"], "ppo": "sb3", "timesteps": 64}
    (folder / "card.json").write_text(json.dumps(card))
    target = resolve_target(str(folder))
    assert train_defaults(target)["from"] == "the model card"
    kw = dict(eval_episodes=1, ppo_kwargs=TINY_PPO["ppo_kwargs"])
    rec = train_policy(target, **kw)
    assert rec["timesteps"] == 64 and rec["ppo"]["source"].startswith("stable-baselines3")
    assert rec["train_settings"] == {"timesteps": 64, "ppo": "sb3", "ppo_tries": 1,
                                     "from": "the model card"}  # fmt: skip
    rec = train_policy(target, timesteps=64, ppo="zoo", **kw)
    assert rec["ppo"]["source"].startswith("rl-zoo3 2.9.2 hyperparams/ppo.yml")
    assert rec["train_settings"]["from"] == "the model card, with timesteps, ppo given"


def test_the_oracle_takes_the_settings_of_its_envs_kind():
    from gym_drex.bench.target import train_defaults

    assert train_defaults(resolve_target("Hopper-v5"))["ppo"] == "sb3"
    assert train_defaults(resolve_target("Pendulum-v1"))["from"] == "the env's kind (continuing)"
