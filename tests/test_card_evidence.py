"""benchmarks/card_evidence.py: a card's evidence from results rows, each traced."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("card_evidence", ROOT / "benchmarks/card_evidence.py")
card_evidence = importlib.util.module_from_spec(spec)
spec.loader.exec_module(card_evidence)


def _row(variant, seed, ppo="stable-baselines3 defaults", tries=None, fwd=None, **config):
    from gym_drex import FitConfig

    ev = {"true_mean": 1000.0 + seed, **({"true_parts": {"reward_forward": fwd}} if fwd else {})}
    train = {"seed": seed, "timesteps": 1_000_000, "ppo": {"source": ppo}, "eval": ev}
    if tries:
        train["ppo_tries"] = {"tried": [{}] * tries}
    fit = {"config": {**FitConfig(seed=seed).to_dict(), "noise": "ou", **config}}
    return {"env_id": "Walker2d-v5", "variant": variant, "seed": seed, "fit": fit,
            "train": train}


def test_only_fresh_default_fits_with_the_cards_settings_count(tmp_path):
    rows = [_row("improved", 100, fwd=[300.0, 100.0]), _row("improved", 4),  # not fresh
            _row("improved", 101, still_pose=True),  # not the default fit
            _row("improved", 102, ppo="rl-zoo3 2.9.2"),  # other PPO settings
            _row("improved", 103, tries=2),  # other PPO settings
            _row("oracle", 100), _row("oracle", 100)]  # the same cell twice: counted once
    path = tmp_path / "rows.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    card = {"env_id": "Walker2d-v5", "sha256": "s", "metrics": {"demo_mean_return": 455.6},
            "train": {"ppo": "sb3", "ppo_tries": 1, "timesteps": 1_000_000}}
    ev = card_evidence.evidence(card, [path], [])
    rel = card_evidence._rel(path)
    assert ev["fresh_fits"] == [{"fit_seed": 100, "ppo_seed": 100, "true_return": 1100.0,
                                 "forward_return": 200.0, "results": rel}]
    assert ev["oracle"] == [{"ppo_seed": 100, "true_return": 1100.0, "results": rel}]
    assert ev["demonstrator_return"] == 455.6 and ev["bundled"] == []
