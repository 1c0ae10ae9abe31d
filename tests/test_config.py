import dataclasses

import pytest

from gym_drex.fit.config import FitConfig


def test_presets_are_the_design_table():
    imp, base = FitConfig.improved(), FitConfig.drex()
    assert (imp.gamma, imp.eta, imp.clip) == (0.99, 0.1, 50.0)
    assert (imp.fixed_horizon, imp.horizon, imp.noise) == (True, 1000, "ou")
    assert base.noise == "epsilon"  # D-REX's own noise type
    assert (imp.ensemble_size, imp.normalize_input, imp.output) == (1, True, "tanh")
    assert imp.n_fits == FitConfig.drex().n_fits == 1
    assert (base.gamma, base.eta, base.clip, base.fixed_horizon) == (1.0, 0.0, None, False)
    assert (base.ensemble_size, base.normalize_input, base.output) == (3, False, "linear")
    # D-REX's released code: short rollouts compared whole, pairs per net, L2 on weights.
    assert (base.short_rollouts, base.pairs_per_net) == ("whole", True)
    assert (base.reward_weight_decay, base.decay_biases) == (0.02, False)
    assert (imp.short_rollouts, imp.pairs_per_net, imp.decay_biases) == ("drop", False, True)
    assert FitConfig() == imp


def test_a_baseline_recorded_before_the_released_code_options_is_not_the_preset_now():
    """A drex config recorded before short_rollouts, pairs_per_net and decay_biases
    existed ran with them off: read back, it says so, and it no longer matches the
    preset, so a grid reruns that cell instead of taking it as done."""
    from gym_drex.bench.grid import knobs_match

    old = FitConfig.drex().to_dict()
    for knob in ("short_rollouts", "pairs_per_net", "decay_biases"):
        del old[knob]
    old["reward_weight_decay"] = 1e-4
    back = FitConfig.from_dict(old)
    assert (back.short_rollouts, back.pairs_per_net, back.decay_biases) == ("drop", False, True)
    assert back == FitConfig.drex(short_rollouts="drop", pairs_per_net=False,
                                  reward_weight_decay=1e-4, decay_biases=True)  # fmt: skip
    assert not knobs_match(old, FitConfig.drex().to_dict())
    assert knobs_match(FitConfig.drex().to_dict(), FitConfig.drex().to_dict())


def test_every_knob_has_help_text_and_presets_take_overrides():
    for f in dataclasses.fields(FitConfig):
        assert f.metadata.get("help"), f"{f.name} has no help text"
    assert FitConfig.drex(eta=0.2).eta == 0.2 and FitConfig.drex(eta=0.2).gamma == 1.0


def test_levels_run_from_zero_to_just_under_one():
    lv = FitConfig().levels
    assert len(lv) == 20 and lv[0] == 0 and lv[-1] == 0.95


def test_round_trip():
    c = FitConfig.drex(noise="ou", reward_hidden=(64,))
    assert FitConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown FitConfig field"):
        FitConfig.from_dict({"gama": 0.9})


@pytest.mark.parametrize(
    "kw, name",
    [({"eta": 1.0}, "eta"), ({"gamma": 0}, "gamma"), ({"clip": -1.0}, "clip"),
     ({"noise": "pink"}, "noise"), ({"snippet_length": 2000}, "snippet_length"),
     ({"noise_levels": 1}, "noise_levels"), ({"max_noise": 1.0}, "max_noise"),
     ({"n_pairs": 0}, "n_pairs"), ({"noise_margin": 0.99}, "noise_margin"),
     ({"noise_margin": 0.0}, "noise_margin"), ({"seed": -1}, "seed"),
     ({"noise_levels": 4.0}, "noise_levels"), ({"reward_patience": 0}, "reward_patience"),
     ({"n_fits": 0}, "n_fits"), ({"n_fits": 2.0}, "n_fits"), ({"fit_tries": 0}, "fit_tries"),
     ({"fit_tries": 2, "n_fits": 2}, "fit_tries"), ({"reward_lr": -1.0}, "reward_lr"),
     ({"reward_lr": float("nan")}, "reward_lr"), ({"bc_lr": 0}, "bc_lr"),
     ({"reward_weight_decay": -1e-4}, "reward_weight_decay"), ({"gamma": "0.99"}, "gamma"),
     ({"fixed_horizon": "False"}, "fixed_horizon"), ({"use_action": 1}, "use_action"),
     ({"clip": float("inf")}, "clip"), ({"still_pose_level": "0.5"}, "still_pose_level")],
)  # fmt: skip
def test_bad_values_name_the_knob(kw, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        FitConfig(**kw)


def test_unknown_preset_suggests():
    with pytest.raises(ValueError, match="Did you mean 'drex'"):
        FitConfig.preset("dreks")


def test_offset_rule():
    assert FitConfig.improved().offset == "absorbing"
    assert FitConfig.drex().offset == "floor"
    with pytest.raises(ValueError, match="`offset` should be one of"):
        FitConfig(offset="zero")
    old = FitConfig.improved().to_dict()
    del old["offset"]  # recorded before the knob existed: it ran the floor rule
    assert FitConfig.from_dict(old).offset == "floor"
