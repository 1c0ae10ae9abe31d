"""Tests of gym_drex/bench/train.py and the `train` verb (tiny PPO budgets)."""

import json

import pytest
from fit_helpers import pendulum_demos, tiny_config

import gym_drex
from gym_drex.cli import main
from gym_drex.bench.train import (
    _check_eval_env,
    _safe_policy_kwargs,
    evaluate_policy,
    load_trained_policy,
    policy_paths,
    ppo_hyperparams,
    resolve_target,
    train_policy,
)


@pytest.fixture(scope="module")
def pendulum_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl") / "pendulum"
    gym_drex.fit(pendulum_demos(), config=tiny_config(), out_dir=out)
    return out


def test_zoo_hyperparameters_are_read_from_the_installed_package():
    kw, info = ppo_hyperparams("Hopper-v5")
    assert info["zoo_key"] == "Hopper-v4" and info["source"].startswith("rl-zoo3")
    assert kw["n_steps"] == 512 and kw["batch_size"] == 32
    from torch import nn

    assert kw["policy_kwargs"]["activation_fn"] is nn.ReLU
    assert info["normalize"] == {"norm_obs": True, "norm_reward": True}
    assert isinstance(info["settings"]["policy_kwargs"], str)  # recorded as in the zoo


def test_no_zoo_entry_means_sb3_defaults_plus_vecnormalize():
    kw, info = ppo_hyperparams("CartPole-v0")
    assert kw == {} and "defaults" in info["source"] and info["normalize"]["norm_obs"]


def test_policy_kwargs_are_parsed_without_eval():
    got = _safe_policy_kwargs("dict(log_std_init=-2, net_arch=dict(pi=[64], vf=[64]))")
    assert got == {"log_std_init": -2, "net_arch": {"pi": [64], "vf": [64]}}
    with pytest.raises(ValueError, match="unsupported"):
        _safe_policy_kwargs("dict(x=__import__('os').system('true'))")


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


def test_train_policy_record(pendulum_model, tmp_path):
    out = tmp_path / "rec.json"
    rec = train_policy(resolve_target(str(pendulum_model)), timesteps=256, eval_episodes=2,
                       out=out)  # fmt: skip
    assert json.loads(out.read_text()) == json.loads(json.dumps(rec))
    ev = rec["eval"]
    assert ev["episodes"] == 2 and len(ev["true_returns"]) == 2 and len(ev["learned_returns"]) == 2
    assert rec["variant"] == "learned" and rec["ppo"]["source"].startswith("rl-zoo3")
    assert rec["reward_card"]["id"] == "DREX-Pendulum-v0" and rec["reward_card"]["fit_config"]
    assert rec["reward_card"]["backend"] == "onnxruntime"  # tiny_config: a 32x32 hidden net
    for k in ("gym_drex", "gymnasium", "stable_baselines3", "torch"):
        assert k in rec["versions"]
    with pytest.raises(ValueError, match="`timesteps`"):
        train_policy(resolve_target("Pendulum-v1"), timesteps=0)


def test_a_registered_model_whose_card_widens_the_obs_is_refused(model_store):
    """The card's env_kwargs reach a DREX id through its registration, not through
    Target.env_kwargs: the check still sees them."""
    model_store.add("wide", model_id="DREX-TestWide-v0", obs_dim=18,
                    env_kwargs={"exclude_current_positions_from_observation": False})
    model_store.register()
    with pytest.raises(ValueError, match=r"exclude_current_positions_from_observation.*"
                                         r"evaluated on the standard HalfCheetah-v5"):
        train_policy(resolve_target("DREX-TestWide-v0"), timesteps=64)


def test_ppo_overrides_are_plain_ppo_arguments():
    from gym_drex.bench.train import check_ppo_overrides

    assert check_ppo_overrides({"target_kl": None, "normalize_advantage": False}) == {
        "target_kl": None, "normalize_advantage": False}
    with pytest.raises(ValueError, match=r"cannot set \['seed'\]: train_policy sets them"):
        check_ppo_overrides({"seed": 3})
    with pytest.raises(ValueError, match=r"constants, not the zoo's 'lin_...' schedules.*"
                                         r"learning_rate is 'lin_1e-3'"):
        check_ppo_overrides({"learning_rate": "lin_1e-3"})
    with pytest.raises(ValueError, match=r"gamma is nan"):
        check_ppo_overrides({"gamma": float("nan")})
    with pytest.raises(ValueError, match=r"unknown: \['gama'\]; allowed: \[.*'gamma'"):
        check_ppo_overrides({"gama": 0.9})


def test_vecnormalize_discounts_with_the_overridden_gamma(monkeypatch):
    import stable_baselines3.common.vec_env as vec_env

    seen = {}

    class Spy(vec_env.VecNormalize):  # a subclass: SB3 checks isinstance against it
        def __init__(self, venv, **kw):
            seen.update(kw)
            super().__init__(venv, **kw)

    monkeypatch.setattr(vec_env, "VecNormalize", Spy)
    rec = train_policy(resolve_target("Pendulum-v1"), timesteps=64, eval_episodes=1,
                       ppo="sb3", ppo_kwargs={"gamma": 0.9})  # fmt: skip
    assert seen["gamma"] == 0.9 and rec["ppo"]["overrides"] == {"gamma": 0.9}


def test_train_policy_routes_mujoco_warnings(monkeypatch):
    import mujoco

    from gym_drex.bench import train as rl

    seen = []

    def spy(*a, **kw):
        seen.append(mujoco.get_mju_user_warning())
        raise KeyboardInterrupt  # stop before any training

    monkeypatch.setattr(rl, "ppo_hyperparams", spy)
    with pytest.raises(KeyboardInterrupt):
        train_policy(resolve_target("Pendulum-v1"), timesteps=64)
    assert seen[0] is not None and mujoco.get_mju_user_warning() is None


def test_env_kwargs_the_standard_env_cannot_evaluate_are_refused_before_training():
    """The policy is scored on the standard env: kwargs that change its observation are
    refused up front; kwargs that keep the spaces (a cost weight) pass."""
    wide = resolve_target("HalfCheetah-v5",
                          env_kwargs={"exclude_current_positions_from_observation": False})
    with pytest.raises(ValueError, match=r"`env_kwargs` .* make the observation_space of the "
                                         r"env PPO trains in .* evaluated on the standard "
                                         r"HalfCheetah-v5"):
        train_policy(wide, timesteps=64)
    _check_eval_env(resolve_target("HalfCheetah-v5", env_kwargs={"ctrl_cost_weight": 0.0}))


def test_train_verb(pendulum_model, tmp_path, capsys):
    out = tmp_path / "rec.json"
    code = main(["train", "Pendulum-v1", "--timesteps", "128", "--eval-episodes", "1",
                 "-o", str(out)])  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "oracle PPO on Pendulum-v1" in text and "true return over 1 episodes" in text
    assert json.loads(out.read_text())["variant"] == "oracle"


def test_sb3_defaults_on_request():
    kw, info = ppo_hyperparams("HalfCheetah-v5", "sb3")
    assert kw == {} and "asked for" in info["source"]
    with pytest.raises(ValueError, match="`source`"):
        ppo_hyperparams("HalfCheetah-v5", "tuned")


def test_train_verb_ppo_kwargs(tmp_path, capsys):
    out = tmp_path / "rec.json"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "--ppo-kwargs", '{"n_epochs": 1, "gamma": 0.9}',
                 "-o", str(out)]) == 0  # fmt: skip
    ppo = json.loads(out.read_text())["ppo"]
    assert ppo["overrides"] == {"n_epochs": 1, "gamma": 0.9} and ppo["settings"]["gamma"] == 0.9
    assert "+ overrides" in capsys.readouterr().out
    assert main(["train", "Pendulum-v1", "--ppo-kwargs", "[1]"]) == 1
    assert "`--ppo-kwargs` should be a JSON object" in capsys.readouterr().err
    assert main(["train", "Pendulum-v1", "--ppo-kwargs", '{"gama": 0.9}']) == 1
    assert "unknown: ['gama']" in capsys.readouterr().err


def test_policy_selection_keeps_the_run_and_reads_no_true_reward(pendulum_model):
    import drex_test_envs  # noqa: F401  (DrexTestNoisyPendulum-v0: Pendulum, noise reward)

    kw = dict(timesteps=4096, eval_episodes=2, ppo="sb3", seed=3)
    plain = train_policy(resolve_target(str(pendulum_model)), **kw)
    sel = train_policy(resolve_target(str(pendulum_model)), select_every=1024,
                       select_episodes=2, **kw)  # fmt: skip
    # The checks draw no random numbers: the final policy is the plain run's.
    assert sel["eval"] == plain["eval"]
    s = sel["selection"]
    # Rollouts of 2048: a check at the start of the second, and one after training.
    assert [h["step"] for h in s["history"]] == [2048, 4096]
    best = max(s["history"], key=lambda h: h["mean"])
    assert (s["best_step"], s["best_mean"]) == (best["step"], best["mean"])
    assert s["env_steps"] == 2 * 2 * 200 and sel["times_s"]["selection"] > 0
    ev = sel["eval_selected"]
    assert ev["episodes"] == 2 and len(ev["true_returns"]) == 2
    if s["best_step"] == 4096:
        assert ev == sel["eval"]
    # The same run on an env whose own reward is noise: the choice is unchanged, the
    # true returns are not (they are read only to score the kept policy).
    noisy = train_policy(resolve_target(str(pendulum_model), env="DrexTestNoisyPendulum-v0"),
                         select_every=1024, select_episodes=2, **kw)  # fmt: skip
    assert noisy["selection"]["history"] == s["history"]
    assert noisy["eval_selected"]["learned_returns"] == ev["learned_returns"]
    assert noisy["eval_selected"]["true_returns"] != ev["true_returns"]


def test_policy_selection_arguments_are_checked():
    for bad in (0, -5, 1.5):
        with pytest.raises(ValueError, match="`select_every` should be a positive"):
            train_policy(resolve_target("Pendulum-v1"), timesteps=64, select_every=bad)
    with pytest.raises(ValueError, match="`select_episodes` should be a positive integer"):
        train_policy(resolve_target("Pendulum-v1"), timesteps=64, select_every=10,
                     select_episodes=0)  # fmt: skip


def test_train_verb_select(tmp_path, capsys):
    out = tmp_path / "rec.json"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "--ppo-kwargs", '{"n_steps": 32, "batch_size": 32}',
                 "--select-every", "32", "--select-episodes", "1", "-o", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert [h["step"] for h in rec["selection"]["history"]] == [32, 64]
    assert "kept the policy of step" in capsys.readouterr().out


def test_ppo_tries_keep_the_run_whose_kept_policy_scores_best(pendulum_model, tmp_path):
    import drex_test_envs  # noqa: F401  (DrexTestNoisyPendulum-v0: Pendulum, noise reward)

    kw = dict(timesteps=256, eval_episodes=2, ppo="sb3", seed=3, select_every=128,
              select_episodes=2, ppo_kwargs={"n_steps": 128, "batch_size": 64})  # fmt: skip
    target = resolve_target(str(pendulum_model))
    rec = train_policy(target, ppo_tries=3, save_policy=tmp_path / "new" / "p", **kw)
    tries = rec["ppo_tries"]
    assert [t["seed"] for t in tries["tried"]] == [3, 1003, 2003]
    scores = [t["score"] for t in tries["tried"]]
    kept = scores.index(max(scores))  # the first of equal best scores
    assert tries["kept_seed"] == 3 + 1000 * kept
    assert rec["seed"] == 3 and rec["selection"]["best_mean"] == scores[kept]
    # The kept run's files, in a folder made for them; the other runs' are gone.
    assert sorted(rec["saved"]) == ["final", "final_obs_norm", "selected", "selected_obs_norm"]
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == [
        "p.obs_norm.npz", "p.selected.obs_norm.npz", "p.selected.zip", "p.zip"]  # fmt: skip
    policy = load_trained_policy(tmp_path / "new" / "p")
    assert evaluate_policy(policy, None, "Pendulum-v1", episodes=2, seed=10_003,
                           reward_model=str(pendulum_model)) == rec["eval"]  # fmt: skip
    # The first try is the single run; every try is scored on the same episodes.
    single = train_policy(target, **kw)
    assert tries["tried"][0]["score"] == single["selection"]["best_mean"]
    assert tries["tried"][0]["true_mean_selected"] == single["eval_selected"]["true_mean"]
    assert tries["tried"][kept]["true_mean"] == rec["eval"]["true_mean"]
    assert rec["times_s"]["train"] == pytest.approx(sum(t["train_s"] for t in tries["tried"]),
                                                    abs=0.05)  # fmt: skip
    # The same runs where the env's own reward is noise: the same run is kept, as
    # the choice reads only the learned reward.
    noisy = train_policy(resolve_target(str(pendulum_model), env="DrexTestNoisyPendulum-v0"),
                         ppo_tries=3, **kw)  # fmt: skip
    assert noisy["ppo_tries"]["kept_seed"] == tries["kept_seed"]
    assert [t["score"] for t in noisy["ppo_tries"]["tried"]] == scores
    assert [t["true_mean"] for t in noisy["ppo_tries"]["tried"]] != [
        t["true_mean"] for t in tries["tried"]]  # fmt: skip


def test_rescoring_scores_the_kept_policy_on_other_starts(pendulum_model, tmp_path):
    import drex_test_envs  # noqa: F401  (DrexTestNoisyPendulum-v0: Pendulum, noise reward)

    from gym_drex.bench.train import RESCORE_SEED

    kw = dict(timesteps=256, eval_episodes=2, ppo="sb3", seed=3, select_every=128,
              select_episodes=2, ppo_kwargs={"n_steps": 128, "batch_size": 64})  # fmt: skip
    target = resolve_target(str(pendulum_model))
    plain = train_policy(target, **kw)
    rec = train_policy(target, rescore_episodes=3, save_policy=tmp_path / "p", **kw)
    # Rescoring draws no random numbers and comes after training: the run, its checks
    # and both evaluations are the plain run's.
    for key in ("eval", "eval_selected"):
        assert rec[key] == plain[key]
    assert rec["selection"]["history"] == plain["selection"]["history"]
    rescore = rec["selection"]["rescore"]
    assert rescore["episodes"] == 3 and len(rescore["returns"]) == 3
    assert rescore["mean"] == pytest.approx(sum(rescore["returns"]) / 3, abs=1e-3)
    assert rec["selection"]["env_steps"] == plain["selection"]["env_steps"] + 3 * 200
    # Its episodes are the kept policy's on the training reward, from starts seeded
    # RESCORE_SEED + seed + episode, which no check or evaluation used.
    kept = load_trained_policy(tmp_path / "p.selected.zip")
    again = evaluate_policy(kept, None, "Pendulum-v1", episodes=3, seed=RESCORE_SEED + 3,
                            reward_model=str(pendulum_model))  # fmt: skip
    assert rescore["returns"] == pytest.approx(again["learned_returns"], rel=1e-4)
    assert again["learned_returns"][:2] != pytest.approx(rec["eval_selected"]["learned_returns"])
    # With several runs the rescore chooses, and it reads no true reward either.
    tries = train_policy(target, rescore_episodes=2, ppo_tries=2, **kw)["ppo_tries"]
    noisy = train_policy(resolve_target(str(pendulum_model), env="DrexTestNoisyPendulum-v0"),
                         rescore_episodes=2, ppo_tries=2, **kw)["ppo_tries"]  # fmt: skip
    rescores = [t["rescore"] for t in tries["tried"]]
    assert tries["kept_seed"] == [3, 1003][rescores.index(max(rescores))]
    assert "rescore" in tries["rule"] and noisy["kept_seed"] == tries["kept_seed"]
    assert [t["rescore"] for t in noisy["tried"]] == rescores
    for t in tries["tried"]:
        assert set(t) >= {"score", "rescore", "learned_mean_selected", "true_mean_selected"}


def test_ppo_tries_compare_the_rescore_where_the_two_scores_disagree(monkeypatch):
    # Made-up runs whose kept scores and rescores order them oppositely: the rule
    # follows the rescore when it is on, the kept score otherwise.
    import gym_drex.bench.train as rl

    def fake_run(*, seed, rescore_episodes, **_):
        best, again = {0: (200.0, 60.0), 1000: (150.0, 140.0)}[seed]
        sel = {"best_mean": best, "best_step": 64,
               **({"rescore": {"episodes": 1, "mean": again}} if rescore_episodes else {})}
        ev = {"true_mean": float(seed), "learned_returns": [again]}
        return {"selection": sel, "eval": ev, "eval_selected": ev,
                "times_s": {"train": 1.0, "eval": 0.1, "selection": 0.1}}  # fmt: skip

    monkeypatch.setattr(rl, "_train_run", fake_run)
    run = dict(rescore_episodes=1)
    assert rl._train_tries(run, 0, 2, 1, (), None, False)["ppo_tries"]["kept_seed"] == 1000
    run = dict(rescore_episodes=0)
    assert rl._train_tries(run, 0, 2, 1, (), None, False)["ppo_tries"]["kept_seed"] == 0


def test_rescoring_arguments_are_checked(capsys):
    t = resolve_target("Pendulum-v1")
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="`rescore_episodes` should be an integer of 0 or"):
            train_policy(t, timesteps=64, select_every=32, rescore_episodes=bad)
    with pytest.raises(ValueError, match="`rescore_episodes` = 2 needs `select_every`"):
        train_policy(t, timesteps=64, rescore_episodes=2)
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "--ppo-kwargs", '{"n_steps": 32, "batch_size": 32}',
                 "--select-every", "32", "--select-episodes", "1", "--rescore-episodes", "1",
                 "--ppo-tries", "2"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "rescored on 1 other starts: " in text
    assert "PPO runs tried (training-reward rescore of each kept policy)" in text


def test_ppo_tries_in_worker_processes_match_one_after_another(pendulum_model):
    kw = dict(timesteps=128, eval_episodes=1, ppo="sb3", seed=0, select_every=64,
              select_episodes=1, rescore_episodes=1, ppo_kwargs={"n_steps": 64, "batch_size": 64},
              ppo_tries=2)  # fmt: skip
    target = resolve_target(str(pendulum_model))
    a, b = train_policy(target, **kw), train_policy(target, workers=2, **kw)
    assert "rescore" in b["selection"] and "rescore" in b["ppo_tries"]["tried"][1]
    drop = ("train_s",)
    assert [{k: v for k, v in t.items() if k not in drop} for t in a["ppo_tries"]["tried"]] == [
        {k: v for k, v in t.items() if k not in drop} for t in b["ppo_tries"]["tried"]]  # fmt: skip
    assert a["eval_selected"] == b["eval_selected"]


def test_saved_policies_replay_their_evaluations(pendulum_model, tmp_path):
    # The final and the kept policy, each with its observation statistics (SB3's
    # defaults plus VecNormalize), give the record's returns again when loaded.
    rec = train_policy(resolve_target(str(pendulum_model)), timesteps=256, eval_episodes=2,
                       ppo="sb3", seed=1, select_every=128, select_episodes=1,
                       ppo_kwargs={"n_steps": 128, "batch_size": 64},
                       save_policy=tmp_path / "pol.zip")  # fmt: skip
    assert rec["saved"] == {k: str(v) for k, v in policy_paths(tmp_path / "pol.zip").items()}
    for name, ev in (("pol.zip", rec["eval"]), ("pol.selected.zip", rec["eval_selected"])):
        policy = load_trained_policy(tmp_path / name)
        assert policy.obs_stats is not None and policy.obs_stats["mean"].shape == (3,)
        assert evaluate_policy(policy, None, "Pendulum-v1", episodes=2, seed=10_001,
                               reward_model=str(pendulum_model)) == ev  # fmt: skip
    # The zoo's Pendulum settings do not normalise: saved over the same path, such a
    # run leaves no older statistics for its policy to be paired with.
    again = train_policy(resolve_target(str(pendulum_model)), timesteps=64, eval_episodes=1,
                         save_policy=tmp_path / "pol.zip")  # fmt: skip
    assert again["saved"] == {"final": str(tmp_path / "pol.zip")}
    assert not (tmp_path / "pol.obs_norm.npz").exists()
    assert load_trained_policy(tmp_path / "pol").obs_stats is None
    # Statistics without their arrays are refused, naming the file.
    import numpy as np

    np.savez(tmp_path / "pol.obs_norm.npz", epsilon=1e-8)
    with pytest.raises(ValueError, match=r"observation statistics .*pol\.obs_norm\.npz"):
        load_trained_policy(tmp_path / "pol.zip")


def test_ppo_tries_arguments_are_checked(capsys):
    t = resolve_target("Pendulum-v1")
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="`ppo_tries` should be a positive integer"):
            train_policy(t, timesteps=64, select_every=32, ppo_tries=bad)
    with pytest.raises(ValueError, match="`ppo_tries` = 2 needs `select_every`"):
        train_policy(t, timesteps=64, ppo_tries=2)
    with pytest.raises(ValueError, match="`workers` should be a positive integer"):
        train_policy(t, timesteps=64, select_every=32, ppo_tries=2, workers=0)
    with pytest.raises(TypeError, match=r"`env_modules` should be a list .* pass \['my_envs'\]"):
        train_policy(t, timesteps=64, select_every=32, ppo_tries=2, env_modules="my_envs")
    for name in ("timesteps", "eval_episodes"):
        with pytest.raises(ValueError, match=f"`{name}` should be a positive integer. "
                                             "Received '10'"):  # fmt: skip
            train_policy(t, **{"timesteps": 64, name: "10"})
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--workers", "2"]) == 1
    assert "--workers 2 runs PPO tries side by side; it needs --ppo-tries 2" in (
        capsys.readouterr().err)


def test_train_verb_ppo_tries(tmp_path, capsys):
    out = tmp_path / "rec.json"
    assert main(["train", "Pendulum-v1", "--timesteps", "64", "--eval-episodes", "1",
                 "--ppo", "sb3", "--ppo-kwargs", '{"n_steps": 32, "batch_size": 32}',
                 "--select-every", "32", "--select-episodes", "1", "--ppo-tries", "2",
                 "--save-policy", str(tmp_path / "pol"), "-o", str(out)]) == 0  # fmt: skip
    rec = json.loads(out.read_text())
    assert [t["seed"] for t in rec["ppo_tries"]["tried"]] == [0, 1000]
    text = capsys.readouterr().out
    assert "PPO runs tried" in text and f"kept seed {rec['ppo_tries']['kept_seed']}" in text
    assert " s summed over the runs, settings" in text
    assert f"saved {tmp_path / 'pol.zip'}\n" in text and "pol.selected.obs_norm.npz" in text
