"""Tests of gym_drex/bench/ppo_settings.py: the RL Zoo's PPO settings, recorded as data."""

import json
from pathlib import Path

import pytest

from gym_drex.bench.ppo_settings import (
    ZOO_PPO,
    ZOO_SOURCE,
    ZOO_VERSION,
    _safe_policy_kwargs,
    check_ppo_overrides,
    ppo_hyperparams,
)

pytest.importorskip("stable_baselines3")

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


def _recorded_ppo(env_id: str) -> dict:
    """The ``train.ppo`` entry a committed Table 2 row recorded, read from rl-zoo3's
    YAML at the time (rl-zoo3 2.9.2)."""
    for line in (RESULTS / "table2.jsonl").read_text().splitlines():
        row = json.loads(line)
        if row["env_id"] == env_id and row.get("ppo", "zoo") == "zoo":
            return row["train"]["ppo"]
    raise AssertionError(f"no zoo row for {env_id}")


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Hopper-v5"])
def test_recorded_zoo_settings_are_the_ones_table2_ran_with(env_id):
    """The data gives what rl-zoo3's file gave the runs on record: the same source,
    settings, VecNormalize and env count (the settings compare as recorded, the zoo's
    policy_kwargs text included)."""
    _, info = ppo_hyperparams(env_id)
    recorded = _recorded_ppo(env_id)
    for key in ("source", "zoo_key", "normalize", "n_envs", "settings"):
        assert info[key] == recorded[key], key
    assert ZOO_VERSION in info["source"] and ZOO_SOURCE.endswith("hyperparams/ppo.yml")


def test_recorded_zoo_settings_resolve_to_these_ppo_arguments():
    from torch import nn

    kw, info = ppo_hyperparams("Hopper-v5")
    assert (kw["n_steps"], kw["batch_size"], kw["gamma"], kw["n_epochs"]) == (512, 32, 0.999, 5)
    assert kw["policy_kwargs"] == {"log_std_init": -2, "ortho_init": False,
                                   "activation_fn": nn.ReLU,
                                   "net_arch": {"pi": [256, 256], "vf": [256, 256]}}  # fmt: skip
    kw, info = ppo_hyperparams("Walker2d-v5")
    assert kw == {"batch_size": 32, "n_steps": 512, "gamma": 0.99, "learning_rate": 5.05041e-05,
                  "ent_coef": 0.000585045, "clip_range": 0.1, "n_epochs": 20,
                  "gae_lambda": 0.95, "max_grad_norm": 1, "vf_coef": 0.871923}  # fmt: skip
    assert (info["normalize"], info["n_envs"]) == ({"norm_obs": True, "norm_reward": True}, 1)
    kw, info = ppo_hyperparams("Ant-v5")  # the zoo's Ant entry: SB3's defaults, normalised
    assert (kw, info["normalize"], info["zoo_key"]) == ({}, {"norm_obs": True,
                                                             "norm_reward": True}, "Ant-v4")
    kw, info = ppo_hyperparams("Pendulum-v1")
    assert (info["n_envs"], info["normalize"], kw["use_sde"], kw["n_steps"]) == (4, None, True,
                                                                                1024)
    assert sorted(ZOO_PPO) == ["Ant-v4", "HalfCheetah-v4", "Hopper-v4", "Pendulum-v1",
                               "Walker2d-v4"]  # fmt: skip


def test_an_env_without_an_entry_gets_sb3_defaults_plus_vecnormalize():
    kw, info = ppo_hyperparams("CartPole-v1")
    assert kw == {} and info["source"].endswith("(no recorded zoo entry)")
    assert info["normalize"] == {"norm_obs": True, "norm_reward": True}
    kw, info = ppo_hyperparams("HalfCheetah-v5", "sb3")
    assert kw == {} and "asked for" in info["source"] and info["zoo_key"] is None
    with pytest.raises(ValueError, match=r"`ppo` should be 'zoo' or 'sb3'. Received 'tuned'"):
        ppo_hyperparams("HalfCheetah-v5", "tuned")


def test_policy_kwargs_are_parsed_without_eval():
    got = _safe_policy_kwargs("dict(log_std_init=-2, net_arch=dict(pi=[64], vf=[64]))")
    assert got == {"log_std_init": -2, "net_arch": {"pi": [64], "vf": [64]}}
    with pytest.raises(ValueError, match="unsupported"):
        _safe_policy_kwargs("dict(x=__import__('os').system('true'))")


def test_ppo_kwargs_are_plain_ppo_arguments():
    assert check_ppo_overrides({"target_kl": None, "normalize_advantage": False}) == {
        "target_kl": None, "normalize_advantage": False}  # fmt: skip
    with pytest.raises(ValueError, match=r"`ppo_kwargs` cannot set \['seed'\]: train_policy"):
        check_ppo_overrides({"seed": 3})
    with pytest.raises(ValueError, match=r"constants, not schedules\); learning_rate is 'lin_1'"):
        check_ppo_overrides({"learning_rate": "lin_1"})
    with pytest.raises(ValueError, match=r"gamma is nan"):
        check_ppo_overrides({"gamma": float("nan")})
    with pytest.raises(ValueError, match=r"unknown: \['gama'\]; allowed: \[.*'gamma'"):
        check_ppo_overrides({"gama": 0.9})
    kw, info = ppo_hyperparams("Hopper-v5", "sb3", {"n_epochs": 1})
    assert kw == {"n_epochs": 1} and info["overrides"] == {"n_epochs": 1}
    assert info["source"].endswith("+ overrides") and info["settings"] == {"n_epochs": 1}
