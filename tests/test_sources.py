"""Tests for gym_drex/sources.py and the `gym-drex demos` verb."""

from __future__ import annotations

import json
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from gym_drex import Demonstrations
from gym_drex.cli import main
from gym_drex.sources import from_minari, load_policy, record, save_policy

# Small PPO rollouts keep training tests to a second or two.
TINY_PPO = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}


def pd_pendulum(obs: np.ndarray) -> np.ndarray:
    return np.clip([-2.0 * np.arctan2(obs[1], obs[0]) - 0.5 * obs[2]], -2, 2)


class TinyDictEnv(gym.Env):
    """Dict observations; terminates when the position leaves [-1, 1]."""

    observation_space = spaces.Dict(
        {"pos": spaces.Box(-5, 5, (2,), np.float64), "phase": spaces.Discrete(3)}
    )
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = self.np_random.uniform(-0.5, 0.5, 2), 0
        return self._obs(), {}

    def _obs(self):
        return {"pos": self.pos.copy(), "phase": self.t % 3}

    def step(self, action):
        self.pos = self.pos + (0.3 if action else -0.1)
        self.t += 1
        return self._obs(), float(action), bool(np.abs(self.pos).max() > 1), False, {}


@pytest.fixture
def dict_env_id():
    env_id = "DrexTinyDict-v0"
    gym.register(env_id, entry_point=f"{__name__}:TinyDictEnv", max_episode_steps=20)
    yield env_id
    gym.registry.pop(env_id, None)


# -- record --------------------------------------------------------------------------


def test_record_callable_is_seeded_and_consistent():
    demos = record("Pendulum-v1", pd_pendulum, n_episodes=2, seed=7, max_episode_steps=30)
    again = record("Pendulum-v1", pd_pendulum, n_episodes=2, seed=7, max_episode_steps=30)
    np.testing.assert_array_equal(demos.obs, again.obs)
    assert demos.lengths.tolist() == [30, 30]
    assert demos.truncations.sum() == 2 and demos.truncations[[29, 59]].all()
    assert demos.meta["seed"] == 7 and demos.meta["deterministic"] is True
    demos.validate("Pendulum-v1")
    # the first observation of each episode is the reset observation
    env = gym.make("Pendulum-v1")
    np.testing.assert_allclose(demos.episode(1)[0][0], env.reset(seed=8)[0])
    # stored rewards are the env's own: replay the actions
    obs, acts = demos.episode(0)
    env.reset(seed=7)
    total = sum(env.step(a)[1] for a in acts)
    assert total == pytest.approx(demos.returns[0])
    other = record("Pendulum-v1", pd_pendulum, n_episodes=1, seed=8, max_episode_steps=30)
    assert not np.array_equal(other.obs, demos.episode(0)[0])


def test_record_dict_observations_and_termination(dict_env_id, tmp_path):
    demos = record(dict_env_id, lambda obs: int(obs["pos"][0] < 0.8), n_episodes=3, seed=0)
    assert demos.obs_dim == spaces.flatdim(TinyDictEnv.observation_space) == 5
    assert demos.acts.dtype == np.int64 and demos.acts.ndim == 1
    assert demos.terminations.any()
    assert demos.obs_space["type"] == "Dict"
    demos.save(tmp_path / "d.npz")
    Demonstrations.load(tmp_path / "d.npz", env=dict_env_id)
    env = gym.make(dict_env_id)
    first, _ = env.reset(seed=0)
    np.testing.assert_allclose(demos.obs[0], spaces.flatten(TinyDictEnv.observation_space, first))


def test_record_float32_and_errors():
    demos = record(
        "Pendulum-v1", pd_pendulum, n_episodes=1, max_episode_steps=5, obs_dtype=np.float32
    )
    assert demos.obs.dtype == np.float32
    with pytest.raises(ValueError, match="`n_episodes` should be at least 1. Received 0"):
        record("Pendulum-v1", pd_pendulum, n_episodes=0)
    with pytest.raises(ValueError, match="`policy` should be a Stable-Baselines3 model"):
        record("Pendulum-v1", 3, n_episodes=1)


# -- train_demonstrator, load_policy ---------------------------------------------------


def test_train_demonstrator_tiny(tmp_path):
    pytest.importorskip("stable_baselines3")
    from gym_drex.sources import train_demonstrator

    model = train_demonstrator("Pendulum-v1", timesteps=256, seed=1, ppo_kwargs=TINY_PPO)
    info = model.gym_drex_info
    assert info["timesteps_trained"] == 256 and info["seed"] == 1
    assert info["ppo_kwargs"] == TINY_PPO and info["stopped_at_target"] is False
    json.dumps(info)  # stored in the demos' meta

    # a target already met stops at the first evaluation
    early = train_demonstrator(
        "Pendulum-v1",
        timesteps=10_000,
        target_return=-1e9,
        eval_every=64,
        eval_episodes=1,
        ppo_kwargs=TINY_PPO,
    )
    assert early.gym_drex_info["stopped_at_target"] is True
    assert early.num_timesteps == 64 and len(early.gym_drex_info["evals"]) == 1

    path = save_policy(model, tmp_path / "policy.zip")
    loaded = load_policy(path)  # algorithm read from the zip
    assert type(loaded).__name__ == "PPO"
    a = record("Pendulum-v1", model, n_episodes=1, seed=3, max_episode_steps=20)
    b = record("Pendulum-v1", loaded, n_episodes=1, seed=3, max_episode_steps=20)
    np.testing.assert_array_equal(a.acts, b.acts)
    assert b.meta["demonstrator"]["timesteps_trained"] == 256
    s1 = record("Pendulum-v1", loaded, n_episodes=1, deterministic=False, max_episode_steps=20)
    s2 = record("Pendulum-v1", loaded, n_episodes=1, deterministic=False, max_episode_steps=20)
    np.testing.assert_array_equal(s1.acts, s2.acts)  # seeded
    assert not np.array_equal(s1.acts, a.acts)


def test_load_policy_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="`policy` file .*nope.zip"):
        load_policy(tmp_path / "nope.zip")
    (tmp_path / "x.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="is not a Stable-Baselines3 .zip"):
        load_policy(tmp_path / "x.zip")
    import zipfile

    with zipfile.ZipFile(tmp_path / "y.zip", "w") as zf:
        zf.writestr("data", "{}")
    with pytest.raises(ValueError, match="could not tell which algorithm"):
        load_policy(tmp_path / "y.zip")
    with pytest.raises(ValueError, match="did you mean 'ppo'"):
        load_policy(tmp_path / "y.zip", algo="ppoo")


def test_missing_sb3_names_the_extra(monkeypatch):
    import builtins

    from gym_drex import sources as demonstrators

    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "stable_baselines3":
            raise ImportError("no sb3", name="stable_baselines3")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ImportError, match=r"pip install 'gym-drex\[train\]'"):
        demonstrators.train_demonstrator("Pendulum-v1", timesteps=10)


# -- the CLI ---------------------------------------------------------------------------


def test_cli_train_record_and_policy(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    out, policy = tmp_path / "demos.npz", tmp_path / "policy.zip"
    argv = ["demos", "Pendulum-v1", "-o", str(out), "--train-timesteps", "128"]
    argv += ["--ppo-kwargs", json.dumps(TINY_PPO), "--episodes", "2", "--seed", "3"]
    argv += ["--save-policy", str(policy), "--obs-dtype", "float32", "-q"]
    assert main(argv) == 0
    demos = Demonstrations.load(out, env="Pendulum-v1")
    assert demos.n_episodes == 2 and demos.obs.dtype == np.float32
    assert demos.meta["demonstrator"]["timesteps_trained"] == 128
    assert policy.exists()

    # refuses to overwrite without --force, and leaves the file alone
    before = out.read_bytes()
    assert main(argv) == 1
    assert "already exists; pass --force" in capsys.readouterr().err
    assert out.read_bytes() == before

    # record from the saved policy, with a one-line summary
    again = tmp_path / "again.npz"
    rc = main(["demos", "Pendulum-v1", "-o", str(again), "--policy", str(policy)])
    assert rc == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"wrote {again}: Pendulum-v1, 5 episodes, 1000 steps, true return mean")
    assert main(["demos", "Pendulum-v1", "-o", str(again), "--policy", str(policy), "--force",
                 "--episodes", "1", "--stochastic", "-q"]) == 0  # fmt: skip
    assert Demonstrations.load(again).meta["deterministic"] is False


def test_cli_env_module_and_kwargs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("stable_baselines3")
    (tmp_path / "my_drex_envs.py").write_text(
        textwrap.dedent(
            """
            import gymnasium as gym
            if "MyDrexPendulum-v0" not in gym.registry:
                gym.register("MyDrexPendulum-v0",
                             entry_point="gymnasium.envs.classic_control:PendulumEnv",
                             max_episode_steps=10)
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "d.npz"
    argv = ["demos", "MyDrexPendulum-v0", "-o", str(out), "--train-timesteps", "64"]
    argv += ["--ppo-kwargs", json.dumps(TINY_PPO), "--env-module", "my_drex_envs"]
    argv += ["--env-kwargs", '{"g": 3.0}', "--episodes", "1", "-q"]
    try:
        assert main(argv) == 0
    finally:
        gym.registry.pop("MyDrexPendulum-v0", None)
    demos = Demonstrations.load(out)
    assert demos.env_id == "MyDrexPendulum-v0" and demos.env_kwargs == {"g": 3.0}
    assert demos.lengths.tolist() == [10]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--env-kwargs", "{bad"], "`--env-kwargs` should be a JSON object"),
        (["--env-kwargs", "[1]"], "`--env-kwargs` should be a JSON object"),
        (["--episodes", "0"], "`--episodes` should be at least 1"),
        (["--save-policy", "p.zip", "--policy", "x.zip"], "only applies with --train-timesteps"),
        (["--ppo-kwargs", '{"n_steps": 8}'], "`--ppo-kwargs` only applies with --train-timesteps"),
        (["--eval-every", "100"], "`--eval-every` only applies with --train-timesteps"),
        (["--train-timesteps", "10", "--algo", "sac"], "`--algo` only applies with --policy"),
        (["--train-timesteps", "10", "--ppo-kwargs", '{"n_step": 5}'],
         "`--ppo-kwargs` should name arguments of stable_baselines3.PPO; unknown: ['n_step']"),
        (["--train-timesteps", "10", "--env-kwargs", '{"bogus": 1}'],
         "`--env-kwargs` {'bogus': 1} should be keyword arguments Pendulum-v1 takes"),
    ],
)
def test_cli_argument_errors(tmp_path, capsys, extra, message):
    argv = ["demos", "Pendulum-v1", "-o", str(tmp_path / "d.npz")]
    if "--policy" not in extra and "--train-timesteps" not in extra:
        argv += ["--policy", str(tmp_path / "x.zip")]
    assert main(argv + extra) == 1
    assert message in capsys.readouterr().err


def test_cli_refuses_a_folder_or_the_wrong_algorithm(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    policy = save_policy(PPO("MlpPolicy", "Pendulum-v1", n_steps=64, device="cpu"),
                         tmp_path / "ppo.zip")  # fmt: skip
    argv = ["demos", "Pendulum-v1", "--policy", str(policy)]
    assert main(argv + ["-o", str(tmp_path), "--force"]) == 1
    assert "`--output` should be a file to write" in capsys.readouterr().err
    assert main(argv + ["-o", str(tmp_path / "d.npz"), "--algo", "SAC"]) == 1
    assert "--algo 'SAC' does not match" in capsys.readouterr().err  # in CLI words
    assert main(argv + ["-o", str(tmp_path / "d.npz"), "--algo", "a2c", "--episodes", "1",
                        "-q"]) == 0  # A2C shares PPO's policy class  # fmt: skip


def test_cli_needs_env_and_source(tmp_path, capsys):
    assert main(["demos", "-o", str(tmp_path / "d.npz"), "--policy", "x.zip"]) == 1
    assert "`ENV` is required" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: one source is required
        main(["demos", "Pendulum-v1", "-o", str(tmp_path / "d.npz")])


# -- Minari ----------------------------------------------------------------------------


def collect_minari(env_id: str, dataset_id: str, n_episodes: int = 3):
    """Write a small dataset of random actions with Minari's own DataCollector."""
    import minari

    env = minari.DataCollector(gym.make(env_id, max_episode_steps=15))
    env.action_space.seed(0)
    for i in range(n_episodes):
        env.reset(seed=i)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            done = term or trunc
    env.create_dataset(
        dataset_id=dataset_id,
        algorithm_name="random",
        author="gym-drex tests",
        author_email="tests@example.invalid",
        code_permalink="https://example.invalid/gym-drex",
        description="random actions, for tests",
        eval_env=env_id,
    )
    env.close()


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")  # Minari's default storage backend
    pytest.importorskip("jax")  # DataCollector needs it (minari[create])
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def test_from_minari(minari_root, tmp_path):
    dataset_id = "drex-test/cartpole/random-v0"
    collect_minari("CartPole-v1", dataset_id)
    by_id = from_minari(dataset_id)
    by_path = from_minari(minari_root / dataset_id)
    assert by_id.env_id == "CartPole-v1" and by_id.n_episodes == 3
    assert by_id.env_kwargs == {"max_episode_steps": 15}
    assert by_id.meta["source"] == "minari" and by_id.meta["dataset_id"] == dataset_id
    np.testing.assert_array_equal(by_id.obs, by_path.obs)
    by_id.validate("CartPole-v1")
    assert by_id.acts.dtype == np.int64
    np.testing.assert_array_equal(by_id.returns, by_id.lengths)  # CartPole: +1 per step
    assert from_minari(minari_root / dataset_id / "data", n_episodes=2).n_episodes == 2

    out = tmp_path / "m.npz"
    assert main(["demos", "--from-minari", dataset_id, "-o", str(out), "-q"]) == 0
    assert Demonstrations.load(out).n_episodes == 3


def test_from_minari_dict_observations(minari_root, dict_env_id):
    collect_minari(dict_env_id, "drex-test/tinydict/random-v0", n_episodes=2)
    demos = from_minari("drex-test/tinydict/random-v0")
    assert demos.obs_dim == 5 and demos.obs_space["type"] == "Dict"
    demos.validate(dict_env_id)
    env = gym.make(dict_env_id)
    first, _ = env.reset(seed=0)
    np.testing.assert_allclose(demos.obs[0], spaces.flatten(TinyDictEnv.observation_space, first))


def test_from_minari_missing_is_clear(tmp_path, monkeypatch, capsys):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "none"))
    with pytest.raises(FileNotFoundError, match="never downloads; get it with `minari download"):
        from_minari("mujoco/hopper/medium-v0")
    rc = main(["demos", "--from-minari", "mujoco/hopper/medium-v0", "-o", str(tmp_path / "d")])
    assert rc == 1 and "is not in the local Minari datasets folder" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="is not a Minari dataset folder"):
        from_minari(tmp_path)


def test_demos_side_does_not_import_torch():
    import subprocess
    import sys

    code = (
        "import sys, gym_drex.demos, gym_drex.sources, gym_drex.cli.demos; "
        "from gym_drex.cli import build_parser; build_parser(); "
        "assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
