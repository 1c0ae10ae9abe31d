"""Throughput cost of the learned-reward wrappers on HalfCheetah-v5.

Measures env steps per second of

* a single env: ``gym.make("HalfCheetah-v5")`` bare vs wrapped in
  :class:`gym_drex.LearnedRewardWrapper`;
* an 8-env :class:`gymnasium.vector.SyncVectorEnv` bare vs wrapped in
  :class:`gym_drex.LearnedRewardVectorWrapper` (one batched inference per step);

with three reward nets: the bundled ``DREX-HalfCheetah-v0`` (the improved preset's
linear tanh net) as ``gym.make`` loads it (the folded numpy form, see
:mod:`gym_drex._affine`), the same net on onnxruntime, and a 2x256 tanh MLP of the
paper's size built with the onnx helper API, which onnxruntime computes (``--model``
picks one, all three by default). Bare and wrapped runs alternate
within each repeat so drift on a shared machine hits both alike; the figure reported
is the ratio of the medians over the repeats. A breakdown of where the time goes (env
step, inference per call, wrapper bookkeeping) is measured too.

Usage::

    python benchmarks/wrapper_overhead.py            # 7 repeats, writes the results
    python benchmarks/wrapper_overhead.py --quick    # a smoke run, writes nothing
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import gym_drex
from gym_drex import LearnedRewardVectorWrapper, LearnedRewardWrapper, RewardModel
from gym_drex.testing import make_mlp_model

HERE = Path(__file__).resolve().parent
RESULT_JSON = HERE / "results" / "wrapper_overhead.json"
RESULTS_MD = HERE / "RESULTS.md"
START, END = "<!-- wrapper_overhead:start -->", "<!-- wrapper_overhead:end -->"
ENV_ID = "HalfCheetah-v5"
N_ENVS = 8


def run_single(env: gym.Env, actions: np.ndarray) -> float:
    """Steps per second over ``len(actions)`` steps (resets included, as in training)."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def run_vector(envs: gym.vector.VectorEnv, actions: np.ndarray) -> float:
    """Env steps per second (num_envs per call) over ``len(actions)`` vector steps."""
    envs.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    return len(actions) * envs.num_envs / (time.perf_counter() - t0)


def per_call_us(fn, n: int) -> float:
    """Median microseconds per call of ``fn`` over 5 rounds of ``n`` calls."""
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rounds.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(rounds)


def breakdown(model: RewardModel, n: int) -> dict[str, float]:
    """Where the time of one step goes, in microseconds."""
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    a = env.action_space.sample()
    obs = env.step(a)[0]
    wrapped = LearnedRewardWrapper(gym.make(ENV_ID), model)
    wrapped.reset(seed=0)
    session = model._session  # the onnxruntime rows time the session whatever the backend
    one = obs[None].astype(np.float32)
    batch = np.repeat(one, N_ENVS, axis=0)
    batch64 = np.repeat(obs[None], N_ENVS, axis=0)  # float64, as the vector env gives

    def env_step():
        if env.step(a)[3]:
            env.reset()

    def wrapped_step():
        if wrapped.step(a)[3]:
            wrapped.reset()

    def step_then_reward():  # the wrapper's work without the wrapper
        o, _, _, truncated, _ = env.step(a)
        model.reward_one(o)
        if truncated:
            env.reset()

    # The vector step split in two: how long the 8 env steps and the vector wrapper's
    # batched reward call (RewardModel._rewards64) take when they alternate, against
    # the env steps alone.
    vec = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID)] * N_ENVS)
    acts = np.random.default_rng(1).uniform(-1, 1, (n // 4, N_ENVS, 6)).astype(np.float32)
    vec.reset(seed=0)
    alone = per_call_us(lambda: [vec.step(x) for x in acts], 1) / len(acts)
    t_env = t_inf = 0.0
    for _ in range(3):
        for x in acts:
            t0 = time.perf_counter()
            o = vec.step(x)[0]
            t1 = time.perf_counter()
            model._rewards64(o, None)
            t_inf += time.perf_counter() - t1
            t_env += t1 - t0
    vec.close()
    steps = 3 * len(acts)
    return {
        "vector_step_alone_us": alone,
        "vector_step_alternating_us": t_env / steps * 1e6,
        "vector_rewards_8_alternating_us": t_inf / steps * 1e6,
        "env_step_us": per_call_us(env_step, n),
        "wrapped_step_us": per_call_us(wrapped_step, n),
        "step_then_reward_one_us": per_call_us(step_then_reward, n),
        "session_run_1_us": per_call_us(lambda: session.run(["reward"], {"obs": one}), n),
        "reward_one_us": per_call_us(lambda: model.reward_one(obs), n),
        "session_run_8_us": per_call_us(lambda: session.run(["reward"], {"obs": batch}), n),
        "model_call_8_us": per_call_us(lambda: model(batch), n),
        "vector_rewards_8_us": per_call_us(lambda: model._rewards64(batch64, None), n),
    }


MODELS = {
    "bundled": "bundled DREX-HalfCheetah-v0: Sub/Div normalisation, Gemm 17-1, tanh, +1 "
               "(the improved preset's linear reward), with the default backend",
    "bundled_onnxruntime": "the same net on onnxruntime (`backend=\"onnxruntime\"`)",
    "mlp": "Sub/Mul normalisation, Gemm-Tanh 17-256-256-1, tanh output (the paper's size)",
}  # fmt: skip
BACKENDS = {"bundled": "auto", "bundled_onnxruntime": "onnxruntime", "mlp": "auto"}


def measure(repeats: int, single_steps: int, vector_steps: int, which: str = "bundled") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        if which == "mlp":
            path = make_mlp_model(Path(tmp) / "model.onnx", env_id=ENV_ID, obs_dim=17,
                                  hidden=(256, 256))  # fmt: skip
        else:
            path = gym_drex.store.get_model("DREX-HalfCheetah-v0").path
        model = RewardModel.load(path, backend=BACKENDS[which])
        rng = np.random.default_rng(0)
        single_actions = rng.uniform(-1, 1, (single_steps, 6)).astype(np.float32)
        vector_actions = rng.uniform(-1, 1, (vector_steps, N_ENVS, 6)).astype(np.float32)

        bare = gym.make(ENV_ID)
        wrapped = LearnedRewardWrapper(gym.make(ENV_ID), model)
        bare_vec = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID)] * N_ENVS)
        wrapped_vec = LearnedRewardVectorWrapper(
            gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID)] * N_ENVS), model
        )
        run_single(bare, single_actions[:200])  # warm-up
        run_single(wrapped, single_actions[:200])
        run_vector(bare_vec, vector_actions[:20])
        run_vector(wrapped_vec, vector_actions[:20])
        sps = {"single_bare": [], "single_wrapped": [], "vector_bare": [], "vector_wrapped": []}
        for r in range(repeats):
            order = [("bare", bare), ("wrapped", wrapped)]
            for name, env in order if r % 2 == 0 else order[::-1]:
                sps[f"single_{name}"].append(run_single(env, single_actions))
            order = [("bare", bare_vec), ("wrapped", wrapped_vec)]
            for name, env in order if r % 2 == 0 else order[::-1]:
                sps[f"vector_{name}"].append(run_vector(env, vector_actions))
        parts = breakdown(model, n=max(200, single_steps // 5))
        for env in (bare, wrapped, bare_vec, wrapped_vec):
            env.close()

    med = {k: statistics.median(v) for k, v in sps.items()}
    return {
        "benchmark": "wrapper_overhead",
        "env_id": ENV_ID,
        "num_envs": N_ENVS,
        "model": MODELS[which],
        "backend": model.backend,
        "repeats": repeats,
        "single_steps": single_steps,
        "vector_steps": vector_steps,
        "steps_per_s": {k: [round(x, 1) for x in v] for k, v in sps.items()},
        "median_steps_per_s": {k: round(v, 1) for k, v in med.items()},
        "ratio_single": round(med["single_wrapped"] / med["single_bare"], 4),
        "ratio_vector": round(med["vector_wrapped"] / med["vector_bare"], 4),
        "targets": {"single": 0.90, "vector": 0.97},
        "breakdown_us": {k: round(v, 2) for k, v in parts.items()},
        "machine": {
            "cpu_count": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            # 1-minute load average as the run ends (this run's own process included):
            # near 1 on an idle 2-core machine, near 3 with a PPO job on each core.
            "load_average_1min": round(os.getloadavg()[0], 2),
        },
        "versions": {
            "gym_drex": gym_drex.__version__,
            "gymnasium": gym.__version__,
            "onnxruntime": __import__("onnxruntime").__version__,
            "numpy": np.__version__,
        },
    }


def markdown(results: dict[str, dict]) -> str:
    """The RESULTS.md section for the measured models (``bundled`` first)."""
    ok = lambda r, t: "meets" if r >= t else "misses"  # noqa: E731
    first = next(iter(results.values()))
    rows = []
    for which, res in results.items():
        med = res["median_steps_per_s"]
        for label, k, t in (("single env", "single", 0.90),
                            (f"{res['num_envs']}-env SyncVectorEnv", "vector", 0.97)):  # fmt: skip
            r = res["ratio_" + k]
            rows.append(f"| {which} | {res.get('backend', 'onnxruntime')} | {label} | "
                        f"{med[k + '_bare']:.0f} | {med[k + '_wrapped']:.0f} | **{r:.3f}x** | "
                        f">= {t:.2f}x ({ok(r, t)}) |")
    table = "\n".join(["| reward net | backend | setting | bare steps/s | wrapped steps/s | "
                       "ratio | target |", "|---|---|---|---:|---:|---:|---|", *rows])  # fmt: skip
    names = list(results)
    part_rows = [
        ("HalfCheetah-v5 step (with gym.make's wrappers)", "env_step_us"),
        ("the same step, wrapped", "wrapped_step_us"),
        ("`InferenceSession.run`, batch 1", "session_run_1_us"),
        ("`RewardModel.reward_one` alone, hot caches", "reward_one_us"),
        ("`reward_one` between MuJoCo steps (step + reward_one - step)", None),
        ("wrapper bookkeeping (wrapped step - (step + reward_one))", "other"),
        ("`InferenceSession.run`, batch 8", "session_run_8_us"),
        ("`RewardModel.__call__`, batch 8 (shape checks, float32 cast, isfinite)",
         "model_call_8_us"),
        ("the vector wrapper's reward call (`RewardModel._rewards64`), batch 8",
         "vector_rewards_8_us"),
        ("8-env SyncVectorEnv step, alone", "vector_step_alone_us"),
        ("the same step, alternating with the batched reward call",
         "vector_step_alternating_us"),
        ("the vector wrapper's reward call, batch 8, alternating with vector steps",
         "vector_rewards_8_alternating_us"),
    ]

    def val(b: dict, key: str | None) -> float:
        if key is None:
            return b["step_then_reward_one_us"] - b["env_step_us"]
        if key == "other":
            return b["wrapped_step_us"] - b["step_then_reward_one_us"]
        return b[key]

    parts = "\n".join(
        ["| | " + " | ".join(f"{n} (us)" for n in names) + " |",
         "|---|" + "---:|" * len(names)]
        + [f"| {label} | " + " | ".join(f"{val(results[n]['breakdown_us'], k):.1f}"
                                        for n in names) + " |"
           for label, k in part_rows]
    )  # fmt: skip
    nets = "\n".join(f"- {n}: {r['model']}" for n, r in results.items())
    load = first["machine"].get("load_average_1min", "not recorded")
    return f"""{START}
## Wrapper overhead (HalfCheetah-v5)

Command: `python benchmarks/wrapper_overhead.py` ({first['repeats']} repeats, median;
{first['single_steps']} single-env steps and {first['vector_steps']} x {first['num_envs']}
vector steps per repeat, bare and wrapped alternating). Machine:
{first['machine']['cpu_count']}-core CPU, load average {load} at the end of the run
({first['machine']['platform']}), Python {first['machine']['python']},
onnxruntime {first['versions']['onnxruntime']}, gymnasium {first['versions']['gymnasium']}.
Raw numbers: [results/wrapper_overhead.json](results/wrapper_overhead.json). Reward nets:

{nets}

{table}

Where the time goes (median microseconds per call):

{parts}

Reading: the wrapper's own Python (the extra `step` frame, flattening, the `info`
entry) costs a few microseconds a step (the bookkeeping row is a difference of two
medians, so it is within this machine's noise). On onnxruntime the rest is its fixed
cost per call, larger between two MuJoCo steps than with hot caches; the linear net's
folded numpy form (the default backend for it) is one `numpy.dot` and a `math.tanh`.
For a batch, the vector wrapper calls `RewardModel._rewards64`: on that form, a dot,
the bias, the tanh, the shift and a dot as the NaN check, in float64, without
`__call__`'s casts (other backends get `__call__`'s rewards, widened).
The `InferenceSession.run` rows time the onnxruntime session in every column. For the
2x256 MLP, inference between two MuJoCo steps costs more than the same call with hot
caches: the net's ~280 KB of float32 weights are out of L1 after the simulator has
run. On this 2-core machine run-to-run noise is several percent, so ratios move
between runs; they are ratios of medians of alternating bare and wrapped runs, so
load hits both sides alike.
{END}
"""


def update_results_md(text: str) -> None:
    old = RESULTS_MD.read_text() if RESULTS_MD.exists() else "# Benchmark results\n"
    if START in old and END in old:
        head, rest = old.split(START, 1)
        new = head + text.strip() + rest.split(END, 1)[1]
    else:
        new = old.rstrip() + "\n\n" + text.strip() + "\n"
    tmp = RESULTS_MD.with_suffix(".md.tmp")
    tmp.write_text(new)
    os.replace(tmp, RESULTS_MD)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--single-steps", type=int, default=10000)
    parser.add_argument("--vector-steps", type=int, default=1500)
    parser.add_argument("--quick", action="store_true", help="tiny run; write nothing")
    parser.add_argument("--model", choices=["all", *MODELS], default="all")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.single_steps, args.vector_steps = 2, 300, 30
    if args.repeats < 5 and not args.quick:
        parser.error(f"`--repeats` should be at least 5. Received {args.repeats}")
    which = list(MODELS) if args.model == "all" else [args.model]
    results = {w: measure(args.repeats, args.single_steps, args.vector_steps, w) for w in which}
    for w, res in results.items():
        keys = ("median_steps_per_s", "ratio_single", "ratio_vector", "breakdown_us")
        print(w, json.dumps({k: res[k] for k in keys}, indent=2))
    if not args.quick:
        RESULT_JSON.parent.mkdir(parents=True, exist_ok=True)
        RESULT_JSON.write_text(json.dumps(results, indent=2) + "\n")
        update_results_md(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
