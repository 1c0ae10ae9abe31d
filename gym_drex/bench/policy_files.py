"""The files of a trained policy: ``train_policy(save_policy=...)`` and reading them back.

A policy is SB3's zip; where PPO normalised observations, the statistics it was trained
with go beside it as plain arrays (``<stem>.obs_norm.npz``, read with
``allow_pickle=False``), since VecNormalize's own pickle is not a file format to
trust. :class:`TrainedPolicy` applies them, so ``predict`` sees what training saw.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gym_drex._format import atomic_write

__all__ = ["policy_paths", "save_trained", "TrainedPolicy", "load_trained_policy"]


def policy_paths(save_policy: str | os.PathLike) -> dict[str, Path]:
    """Where ``train_policy(save_policy=...)`` writes each file.

    The final policy goes to ``save_policy`` (``.zip`` added if it has no suffix, as
    SB3 does), the kept one (with ``ppo_tries``) beside it as ``<stem>.selected.zip``;
    where PPO normalised observations, each policy's statistics go to
    ``<stem>.obs_norm.npz`` / ``<stem>.selected.obs_norm.npz`` (plain arrays, no pickle).

    Example:
        >>> sorted(p.name for p in policy_paths("runs/hopper").values())
        ['hopper.obs_norm.npz', 'hopper.selected.obs_norm.npz', 'hopper.selected.zip', 'hopper.zip']
    """
    final = Path(save_policy)
    final = final if final.suffix else final.with_suffix(".zip")
    stem = final.name[: -len(final.suffix)]
    return {"final": final, "final_obs_norm": final.with_name(f"{stem}.obs_norm.npz"),
            "selected": final.with_name(f"{stem}.selected{final.suffix}"),
            "selected_obs_norm": final.with_name(f"{stem}.selected.obs_norm.npz")}  # fmt: skip


def save_trained(model, normalizer, paths: dict[str, Path], part: str) -> dict[str, str]:
    """Write ``model`` to ``paths[part]`` and, if ``normalizer`` (a VecNormalize or
    None) normalises observations, its statistics to ``paths[part + "_obs_norm"]``;
    returns the paths written, by part.

    Example:
        >>> import tempfile
        >>> from stable_baselines3 import PPO
        >>> paths = policy_paths(Path(tempfile.mkdtemp()) / "p")
        >>> sorted(save_trained(PPO("MlpPolicy", "Pendulum-v1"), None, paths, "final"))
        ['final']
    """
    from gym_drex.sources import save_policy

    out = {part: str(save_policy(model, paths[part]))}
    if normalizer is not None and normalizer.norm_obs:
        rms = normalizer.obs_rms
        stats = {"epsilon": np.float64(normalizer.epsilon),
                 "clip_obs": np.float64(normalizer.clip_obs)}  # fmt: skip
        if isinstance(rms, dict):  # Dict observations: one statistic per normalised key
            for key in normalizer.norm_obs_keys:
                stats[f"mean/{key}"], stats[f"var/{key}"] = rms[key].mean, rms[key].var
        else:
            stats["mean"], stats["var"] = rms.mean, rms.var
        with atomic_write(paths[part + "_obs_norm"], "wb") as f:
            np.savez(f, **stats)
        out[part + "_obs_norm"] = str(paths[part + "_obs_norm"])
    else:  # load_trained_policy would pair an older run's statistics with this policy
        paths[part + "_obs_norm"].unlink(missing_ok=True)
    return out


@dataclass
class TrainedPolicy:
    """A PPO policy saved by ``gym-drex train --save-policy``, with the observation
    statistics it was trained with; ``predict`` normalises as training did.

    Example:
        >>> stats = {"mean": np.array([1.0]), "var": np.array([4.0]),
        ...          "epsilon": np.array(0.0), "clip_obs": np.array(10.0)}
        >>> TrainedPolicy(model=None, obs_stats=stats).normalize_obs(np.array([5.0]))
        array([2.], dtype=float32)

        :func:`load_trained_policy` makes one from a saved run (its example trains one).
    """

    model: Any
    obs_stats: dict[str, np.ndarray] | None = None

    def normalize_obs(self, obs):
        """``obs`` as the policy saw it in training (SB3's VecNormalize formula).

        Example:
            >>> TrainedPolicy(None).normalize_obs(1.5)
            1.5
        """
        st = self.obs_stats
        if st is None:
            return obs
        eps, clip = float(st["epsilon"]), float(st["clip_obs"])

        def norm(x, mean, var):
            return np.clip((x - mean) / np.sqrt(var + eps), -clip, clip).astype(np.float32)

        if "mean" in st:
            return norm(obs, st["mean"], st["var"])
        out = dict(obs)
        for name in st:
            if name.startswith("mean/"):
                key = name[len("mean/"):]
                out[key] = norm(obs[key], st[name], st[f"var/{key}"])
        return out

    def predict(self, obs, deterministic: bool = True):
        """SB3's ``predict`` on the normalised ``obs``: ``(action, state)``.

        Example:
            >>> class Echo:  # any SB3-like model
            ...     def predict(self, obs, deterministic=True):
            ...         return obs, None
            >>> stats = {"mean": np.array([1.0]), "var": np.array([4.0]),
            ...          "epsilon": np.array(0.0), "clip_obs": np.array(10.0)}
            >>> TrainedPolicy(Echo(), stats).predict(np.array([3.0]))[0]
            array([1.], dtype=float32)
        """
        return self.model.predict(self.normalize_obs(obs), deterministic=deterministic)


def load_trained_policy(path: str | os.PathLike) -> TrainedPolicy:
    """Load a policy written by ``train_policy(save_policy=path)`` (or its
    ``.selected`` sibling) with its observation statistics, if PPO normalised them.

    The statistics are read with ``allow_pickle=False``; the policy zip is SB3's format,
    which runs cloudpickle on parts of it, so load only files you trust.

    Example:
        >>> import pathlib, tempfile
        >>> from gym_drex.bench.train import resolve_target, train_policy
        >>> tiny = {"n_steps": 64, "batch_size": 32, "n_epochs": 1}  # a 64-step run
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "pendulum"
        >>> _ = train_policy(resolve_target("Pendulum-v1"), timesteps=64, eval_episodes=1,
        ...                  ppo="sb3", ppo_kwargs=tiny, save_policy=out)
        >>> policy = load_trained_policy(out)  # ".zip" may be left out
        >>> type(policy.model).__name__, sorted(policy.obs_stats)  # SB3's VecNormalize stats
        ('PPO', ['clip_obs', 'epsilon', 'mean', 'var'])
        >>> action, _ = policy.predict(np.zeros(3, np.float32), deterministic=True)
        >>> action.shape
        (1,)
    """
    from gym_drex.sources import load_policy

    final = Path(path)
    final = final if final.suffix or final.exists() else final.with_suffix(".zip")
    model = load_policy(final, algo="ppo")
    stats_path = policy_paths(final)["final_obs_norm"]  # <stem>.obs_norm.npz beside it
    stats = None
    if stats_path.exists():
        with np.load(stats_path, allow_pickle=False) as z:
            stats = {k: z[k] for k in z.files}
        missing = {"epsilon", "clip_obs"} - set(stats)
        if missing or not any(k == "mean" or k.startswith("mean/") for k in stats):
            raise ValueError(f"`path`'s observation statistics {str(stats_path)!r} should "
                             f"hold epsilon, clip_obs and mean/var arrays. Found "
                             f"{sorted(stats)}")  # fmt: skip
    return TrainedPolicy(model, stats)

