"""Reward fidelity on trajectories better than the demonstrator (as T-REX does).

Two steps, so that a new reward model can be judged without training PPO again:

1. ``collect``: train an oracle PPO (SB3 defaults plus VecNormalize, true reward) and
   keep a policy snapshot every ``--every`` steps. Each snapshot plays ``--episodes``
   deterministic episodes of the standard env; their next observations, actions and
   true returns are saved to ``results/fidelity/<env>/steps_<N>.npz`` (one file per
   snapshot, written atomically). PPO is seeded, so a stopped run restarted with the
   same arguments retrains the same snapshots; it replays each saved one, stops if it
   differs (another simulator or torch build), and keeps the file.
2. ``score MODEL...``: the learned return of every saved episode under each reward
   model, against its true return (Pearson, Spearman), over all snapshots, so the set
   spans worse-than-random to better-than-demonstrator play (and, with a run trained
   with ``--train-env-kwargs '{"forward_reward_weight": -1}'``, running backwards: the
   exploit PPO found on one learned reward). Also reported: the
   correlation on the episodes better than the demonstrator, and where the learned
   return peaks. Writes ``results/fidelity_<env>.json`` and ``.png``.

The true reward is only read here to evaluate; nothing here trains a reward model.

    python benchmarks/fidelity_beyond_demos.py collect --env HalfCheetah-v5 --steps 1000000
    python benchmarks/fidelity_beyond_demos.py score --env HalfCheetah-v5 models/halfcheetah
"""

from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from results_io import model_sha256  # this folder's helpers

HERE = Path(__file__).resolve().parent


def _short(env_id: str) -> str:
    """``"HalfCheetah-v5"`` -> ``"halfcheetah"``; a ``module:`` prefix is dropped."""
    return env_id.split(":")[-1].split("-")[0].lower()


def play(model, vecnorm, env_id: str, episodes: int, seed: int) -> list[dict]:
    """Deterministic episodes of the standard env; obs normalised as PPO saw them."""
    from gym_drex.sources import record

    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    env.close()

    def act(obs):
        batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
        a, _ = model.predict(vecnorm.normalize_obs(batch), deterministic=True)
        return np.clip(a[0], low, high)

    demos = record(env_id, act, n_episodes=episodes, seed=seed, obs_dtype=np.float32)
    return [{"true": float(ret), "obs": o[1:], "act": np.asarray(x, np.float32)}
            for (o, x), ret in zip(demos.episodes(), demos.returns, strict=True)]  # fmt: skip


def collect(a: argparse.Namespace) -> None:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    out_dir = HERE / "results" / "fidelity" / _short(a.env)
    out_dir.mkdir(parents=True, exist_ok=True)
    kwargs = json.loads(a.train_env_kwargs)
    venv = VecNormalize(make_vec_env(a.env, n_envs=1, seed=a.seed, env_kwargs=kwargs))
    # Dict observations (goal-conditioned envs such as PointMaze) need SB3's
    # MultiInputPolicy; the saved episodes hold them flattened, as demos do.
    dict_obs = isinstance(venv.observation_space, gym.spaces.Dict)
    policy = "MultiInputPolicy" if dict_obs else "MlpPolicy"
    ppo = PPO(policy, venv, seed=a.seed, device="cpu", verbose=0)
    trained = 0
    while trained < a.steps:
        ppo.learn(a.every, reset_num_timesteps=False)
        trained += a.every
        target = out_dir / f"{a.tag}steps_{trained:07d}.npz"
        venv.training = False
        eps = play(ppo, venv, a.env, a.episodes, 50_000)
        venv.training = True
        lengths = np.array([len(e["obs"]) for e in eps])
        if target.exists():
            # A resumed run retrains from step 0; its snapshots must be the saved
            # ones, or later files would come from another run (another simulator
            # or torch build, say). Replaying a snapshot costs a few episodes.
            with np.load(target, allow_pickle=False) as z:
                same = np.array_equal(z["lengths"], lengths) and np.allclose(
                    z["true"], [e["true"] for e in eps], rtol=1e-6, atol=1e-6)
            if not same:
                raise SystemExit(f"{target.name}: this run's snapshot differs from the "
                                 "saved one; collect to a new --tag or remove the old files")
            print(f"{trained} steps: matches the saved {target.name}", flush=True)
            continue

        buf = io.BytesIO()
        np.savez_compressed(
            buf, obs=np.concatenate([e["obs"] for e in eps]),
            act=np.concatenate([e["act"] for e in eps]), lengths=lengths,
            true=np.array([e["true"] for e in eps]), steps=np.array(trained),
        )  # fmt: skip
        _write_atomically(target, buf.getvalue())
        print(f"{trained} steps: true {np.mean([e['true'] for e in eps]):.0f}", flush=True)


def load_episodes(env_id: str) -> list[dict]:
    out = []
    for f in sorted((HERE / "results" / "fidelity" / _short(env_id)).glob("*steps_*.npz")):
        with np.load(f, allow_pickle=False) as z:
            ends = np.cumsum(z["lengths"])
            for i, (s, e) in enumerate(zip(ends - z["lengths"], ends, strict=True)):
                out.append({"steps": int(z["steps"]), "true": float(z["true"][i]),
                            "obs": z["obs"][s:e], "act": z["act"][s:e],
                            "tag": f.name.split("steps_")[0]})  # fmt: skip
    return out


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary file, then a rename)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def score(a: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gym_drex import RewardModel, store
    from gym_drex.fit.report import pearson, spearman

    eps = load_episodes(a.env)
    if not eps:
        raise SystemExit(f"no saved episodes for {a.env}: run `collect` first")
    paths = a.models or [str(e.path) for e in store.find_models() if e.env_id == a.env]
    true = np.array([e["true"] for e in eps])
    steps = np.array([e["steps"] for e in eps])
    better = true > a.demo_return if a.demo_return is not None else np.zeros(len(true), bool)
    demo_obs = demo_act = None
    if a.demos:
        from gym_drex import Demonstrations

        demos = Demonstrations.load(a.demos)
        demo_obs, demo_act = demos.scored_steps()  # rewards of s', as in a fit
        demo_obs, demo_act = demo_obs.astype(np.float32), demo_act.astype(np.float32)
    forward = np.array([e["tag"] == "" for e in eps])
    top = np.flatnonzero(forward)[np.argsort(true[forward])[-3:]]  # the 3 best episodes
    backward = np.array([e["tag"] == "backward_" for e in eps])
    scored = []  # (label, sha256, per-step rewards of each episode, of the demos)
    for p in paths:
        m = RewardModel.load(p)
        per_step = [m(e["obs"], e["act"] if m.uses_action else None) for e in eps]
        r_demo = None
        if demo_obs is not None:
            r_demo = m(demo_obs, demo_act if m.uses_action else None)
        scored.append((p, model_sha256(p), per_step, r_demo))
    rows, learned_by = [], {}
    for p, sha, per_step, r_demo in scored:
        learned = np.array([float(x.sum()) for x in per_step])
        learned_by[p] = learned
        row = {"model": p, "sha256": sha, "n": len(true),
               "true_min": float(true.min()),
               "true_max": float(true.max()), "pearson": pearson(learned, true),
               "spearman": spearman(learned, true),
               "true_at_learned_peak": float(true[np.argmax(learned)]),
               "per_step_best3": float(np.mean([per_step[i].mean() for i in top])),
               "true_best3": float(true[top].mean())}  # fmt: skip
        if backward.any():
            row["per_step_backward"] = float(np.mean([per_step[i].mean()
                                                      for i in np.flatnonzero(backward)]))
        if r_demo is not None:
            row["per_step_demos"] = float(r_demo.mean())
            row["demos_learned_return"] = float(r_demo.sum() / demos.n_episodes)
        if better.sum() >= 3:
            row["n_better"] = int(better.sum())
            row["pearson_better"] = pearson(learned[better], true[better])
            row["spearman_better"] = spearman(learned[better], true[better])
        rows.append(row)
    lines = ["| reward model | episodes | true return range | Pearson r | Spearman | "
             "r, better than demo (n) | learned per step: demos / 3 best episodes / "
             "backward |", "|---|---:|---|---:|---:|---:|---|"]  # fmt: skip
    for r in rows:
        b = (f"{r['pearson_better']:.3f} ({r['n_better']})" if "n_better" in r else "-")
        ps = " / ".join(f"{r[k]:.2f}" if k in r else "-"
                        for k in ("per_step_demos", "per_step_best3", "per_step_backward"))
        lines.append(f"| {r['model']} | {r['n']} | {r['true_min']:.0f} to {r['true_max']:.0f} | "
                     f"{r['pearson']:.3f} | {r['spearman']:.3f} | {b} | {ps} |")  # fmt: skip
    print("\n".join(lines))
    if a.no_write:
        return
    base = HERE / "results" / f"fidelity_{_short(a.env)}"
    text = json.dumps({"env": a.env, "demo_return": a.demo_return, "rows": rows}, indent=1)
    _write_atomically(base.with_suffix(".json"), (text + "\n").encode())
    n = len(scored)
    fig, axes = plt.subplots(1, n, figsize=(max(4.5 * n, 7.0), 4), squeeze=False)
    for ax, (p, *_), r in zip(axes[0], scored, rows, strict=True):
        sc = ax.scatter(true, learned_by[p], c=steps, cmap="viridis", s=14)
        if a.demo_return is not None:
            ax.axvline(a.demo_return, color="grey", ls="--", lw=1, label="demos, true")
        if "demos_learned_return" in r:
            ax.axhline(r["demos_learned_return"], color="red", ls=":", lw=1,
                       label="demos, learned")  # fmt: skip
        if a.demo_return is not None or "demos_learned_return" in r:
            ax.legend(loc="lower right", fontsize=8)
        ax.set_xlabel("true return")
        ax.set_ylabel("learned return")
        label = "/".join(Path(p).parts[-2:])
        ax.set_title(f"{label}: r = {r['pearson']:.3f}", fontsize=9)
    fig.colorbar(sc, ax=axes[0].tolist(), label="oracle PPO steps")
    fig.suptitle(f"{a.env.split(':')[-1]}: oracle PPO snapshots, learned vs true return")
    fig.savefig(base.with_suffix(".png"), dpi=80)
    print(f"wrote {base.with_suffix('.json')} and .png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="oracle PPO snapshots -> saved episodes")
    c.add_argument("--env", default="HalfCheetah-v5")
    c.add_argument("--steps", type=int, default=1_000_000)
    c.add_argument("--every", type=int, default=50_000)
    c.add_argument("--episodes", type=int, default=3)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--train-env-kwargs", default="{}",
                   help="JSON kwargs of the env PPO trains in (evaluation always uses the "
                        "standard env), e.g. '{\"forward_reward_weight\": -1}' for a policy "
                        "that runs backwards: play a good reward must score low")
    c.add_argument("--tag", default="", help="file name prefix of this run's snapshots")
    s = sub.add_parser("score", help="score reward models on the saved episodes")
    s.add_argument("--env", default="HalfCheetah-v5")
    s.add_argument("--demo-return", type=float, default=None,
                   help="demonstrator's average true return (for the 'better than' columns)")
    s.add_argument("--demos", default=None,
                   help="demos.npz: also report the demos' mean learned reward per step")
    s.add_argument("--no-write", action="store_true", help="print the table only")
    s.add_argument("models", nargs="*", help="model folders (default: bundled for the env)")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    collect(a) if a.cmd == "collect" else score(a)


if __name__ == "__main__":
    main()
