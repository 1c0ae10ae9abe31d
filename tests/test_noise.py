import numpy as np
import pytest
from gymnasium.spaces import Box, Discrete

from gym_drex.fit.noise import ActionNoise

BOX = Box(-2.0, 2.0, (3,), np.float32)


def run(kind, level, n=20000, space=BOX, seed=0):
    noise = ActionNoise(kind, [level], space, np.random.default_rng(seed))
    greedy = np.zeros((1, *space.shape), space.dtype)
    return np.concatenate([noise(greedy) for _ in range(n)])


def test_epsilon_replaces_a_fraction_uniformly():
    a = run("epsilon", 0.3)
    swapped = np.any(a != 0, axis=1)
    assert swapped.mean() == pytest.approx(0.3, abs=0.02)
    assert np.all(np.abs(a) <= 2)
    assert a[swapped].std() == pytest.approx(4 / np.sqrt(12), rel=0.05)  # uniform on [-2, 2]


def test_epsilon_on_discrete():
    a = run("epsilon", 1.0, n=4000, space=Discrete(4))
    assert set(np.unique(a).tolist()) == {0, 1, 2, 3}


def test_level_zero_is_the_greedy_policy():
    for kind in ("epsilon", "gaussian", "ou"):
        assert np.all(run(kind, 0.0, n=50) == 0)


def test_gaussian_scale_is_level_times_half_range():
    a = run("gaussian", 0.1)
    assert a.std() == pytest.approx(0.1 * 2, rel=0.05)


def test_ou_matches_gaussian_std_but_is_correlated():
    g, ou = run("gaussian", 0.1)[:, 0], run("ou", 0.1)[:, 0]
    assert ou.std() == pytest.approx(g.std(), rel=0.15)
    lag1 = lambda x: np.corrcoef(x[:-1], x[1:])[0, 1]  # noqa: E731
    assert abs(lag1(g)) < 0.05
    assert lag1(ou) == pytest.approx(1 - ActionNoise.theta, abs=0.05)


def test_clipped_to_bounds():
    assert np.all(np.abs(run("gaussian", 0.99, n=2000)) <= 2)
    assert np.all(np.abs(run("ou", 0.99, n=2000)) <= 2)


def test_levels_per_row():
    noise = ActionNoise("epsilon", [0.0, 1.0], BOX, np.random.default_rng(0))
    a = noise(np.zeros((2, 3), np.float32))
    assert np.all(a[0] == 0) and np.any(a[1] != 0)
    with pytest.raises(ValueError, match="`actions` should have 2 rows"):
        noise(np.zeros((3, 3), np.float32))


@pytest.mark.parametrize(
    "args, match",
    [
        (("uniform", [0.1], BOX), "`kind`"),
        (("gaussian", [1.5], BOX), "`levels`"),
        (("ou", [0.1], Discrete(3)), "Box action space"),
        (("gaussian", [0.1], Box(-np.inf, np.inf, (2,))), "finite bounds"),
    ],
)
def test_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        ActionNoise(*args, np.random.default_rng(0))
