"""gym_drex.fit.config: the presets' method tables and what a user configures."""

import dataclasses

import pytest

from gym_drex.fit.config import DREX, IMPROVED, FitConfig, Method


def test_a_user_configures_only_the_decided_fields():
    """FitConfig holds the user's choices and the budget; everything else is the
    preset's method, stated once in its table."""
    user = ["preset", "seed", "noise", "horizon", "offset", "still_pose", "use_action"]
    budget = ["noise_levels", "rollouts_per_level", "eval_rollouts_per_level", "n_pairs",
              "n_val_pairs", "bc_max_epochs", "reward_max_epochs"]  # fmt: skip
    assert [f.name for f in dataclasses.fields(FitConfig)] == user + budget
    assert not {f.name for f in dataclasses.fields(FitConfig)} & {
        f.name for f in dataclasses.fields(Method)} - {"noise", "offset"}  # fmt: skip


def test_improved_is_the_default_and_its_table():
    assert FitConfig() == FitConfig.improved() == FitConfig(preset="improved")
    assert (FitConfig().n_pairs, FitConfig().n_val_pairs, FitConfig().horizon) == (6000, 1000, 1000)
    m = FitConfig().method
    assert m is IMPROVED and (m.noise, m.offset, m.fixed_horizon) == ("ou", "absorbing", True)
    assert (m.gamma, m.eta, m.clip, m.ensemble_size) == (0.99, 0.1, 50.0, 1)
    assert (m.reward_hidden, m.output, m.normalize_input) == ((), "tanh", True)
    assert (m.reward_lr, m.reward_weight_decay, m.decay_biases) == (1e-2, 0.1, True)
    assert (m.snippet_length, m.noise_margin, m.max_noise) == (50, 0.3, 0.95)
    assert (m.reward_patience, m.reward_min_delta, m.still_pose_level) == (2, 1e-3, 0.8)


def test_the_drex_table_is_the_baseline_as_it_ran_before_1_0():
    """FitConfig.drex() before 1.0, field by field: its fits rebuild the same bytes."""
    m = FitConfig.drex().method
    assert m is DREX and (m.noise, m.offset, m.fixed_horizon) == ("epsilon", None, False)
    assert (m.gamma, m.eta, m.clip, m.ensemble_size) == (1.0, 0.0, None, 3)
    assert (m.reward_hidden, m.output, m.normalize_input) == ((256, 256), "linear", False)
    assert (m.reward_lr, m.reward_weight_decay, m.decay_biases) == (1e-4, 0.02, False)
    assert (m.short_rollouts, m.pairs_per_net) == ("whole", True)
    # what the two presets share
    same = ("bc_hidden", "bc_lr", "bc_batch_size", "bc_patience", "bc_val_fraction",
            "max_noise", "snippet_length", "noise_margin", "reward_batch_size",
            "reward_patience", "reward_min_delta", "still_pose_level")  # fmt: skip
    assert all(getattr(DREX, k) == getattr(IMPROVED, k) for k in same)
    assert IMPROVED.bc_hidden == (256, 256) and IMPROVED.reward_batch_size == 64


def test_the_method_tables_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        IMPROVED.gamma = 0.9


def test_levels_run_from_zero_to_just_under_one():
    lv = FitConfig().levels
    assert len(lv) == 20 and lv[0] == 0 and lv[-1] == 0.95


def test_round_trip_and_unknown_fields():
    c = FitConfig.drex(noise="ou", seed=4, still_pose=True)
    assert FitConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match=r"unknown FitConfig field\(s\) \['gamma'\]"):
        FitConfig.from_dict({**FitConfig().to_dict(), "gamma": 0.9})  # a method constant


@pytest.mark.parametrize(
    "kw, name",
    [({"noise": "pink"}, "noise"), ({"offset": "zero"}, "offset"), ({"horizon": 49}, "horizon"),
     ({"noise_levels": 1}, "noise_levels"), ({"n_pairs": 0}, "n_pairs"), ({"seed": -1}, "seed"),
     ({"noise_levels": 4.0}, "noise_levels"), ({"n_val_pairs": 0}, "n_val_pairs"),
     ({"rollouts_per_level": 0}, "rollouts_per_level"), ({"still_pose": 1}, "still_pose"),
     ({"use_action": "False"}, "use_action"), ({"bc_max_epochs": 0}, "bc_max_epochs"),
     ({"eval_rollouts_per_level": -1}, "eval_rollouts_per_level"), ({"seed": True}, "seed"),
     ({"reward_max_epochs": 0}, "reward_max_epochs")],
)  # fmt: skip
def test_bad_values_name_the_field(kw, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        FitConfig(**kw)


def test_unknown_preset_suggests():
    with pytest.raises(ValueError, match="`preset` should be one of .* Did you mean 'drex'"):
        FitConfig(preset="dreks")
