"""gym_drex.fit.kinds: the env kind a fit is for, and the PPO settings its card records."""

import json

import pytest

from gym_drex.fit.kinds import KINDS, env_kind, train_settings


@pytest.mark.parametrize(("env_id", "kind"), [
    ("Hopper-v5", "terminating"), ("Walker2d-v5", "terminating"), ("Ant-v5", "terminating"),
    ("HalfCheetah-v5", "continuing"), ("Pendulum-v1", "continuing"),
])  # fmt: skip
def test_the_kind_is_read_from_the_envs_interface(env_id, kind):
    assert env_kind(env_id) == kind and kind in KINDS


def test_a_custom_env_with_the_option_is_terminating_whatever_its_name():
    import gymnasium as gym

    spec = gym.spec("Hopper-v5")
    gym.register("NotAHopper-v0", entry_point=spec.entry_point, max_episode_steps=1000)
    try:
        assert env_kind("NotAHopper-v0") == "terminating"
    finally:
        gym.registry.pop("NotAHopper-v0")


def test_settings_per_kind():
    assert train_settings("Hopper-v5")["ppo"] == "sb3"
    assert train_settings("HalfCheetah-v5")["ppo"] == "zoo"
    assert train_settings("Hopper-v5", still_pose=True)["ppo_tries"] == 2
    assert {s["timesteps"] for s in map(train_settings, ["Hopper-v5", "Pendulum-v1"])} == {
        1_000_000}


def test_bundled_cards_record_the_settings_of_their_kind():
    from gym_drex.store import bundled_models_dir

    for card in bundled_models_dir().glob("*/card.json"):
        c = json.loads(card.read_text())
        assert c["train"] == train_settings(c["env_id"]), card
