"""Build a bundled model's card ``evidence`` from results rows, every figure traced.

A card's ``evidence`` says what PPO reached with the card's ``train`` settings:

- ``fresh_fits``: default-configuration fits on fit seeds 100 and up (never used to
  choose anything), each followed by PPO (grid rows, variant ``improved``);
- ``bundled``: PPO on the shipped model itself (``gym-drex train DREX-<Env>-v0 -o
  FILE.json`` records, whose reward card has the shipped model's sha256);
- ``oracle``: PPO on the true reward (grid rows, variant ``oracle``).

A row counts only when its PPO settings are the card's (``ppo``, ``ppo_tries``,
``timesteps``); a fit counts as "default" only when its config is ``FitConfig()``'s
but for the seed. Each entry names its results file, relative to the repository, and
gives ``forward_return`` (the true reward's forward part, where the evaluation
recorded it) beside ``true_return``. Nothing here trains or selects anything.

Command (prints the evidence; ``--write`` puts it into the card):

    python benchmarks/card_evidence.py walker2d \\
        --rows benchmarks/results/walker2d_default_fresh.jsonl [--write]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FRESH_SEEDS_FROM = 100


def _settings(train_record: dict) -> dict:
    """The PPO settings a train record ran: ppo, ppo_tries, timesteps."""
    source = train_record["ppo"]["source"]
    tries = train_record.get("ppo_tries")
    return {"ppo": "zoo" if source.startswith("rl-zoo3") else "sb3",
            "ppo_tries": 1 if tries is None else len(tries["tried"]),
            "timesteps": train_record["timesteps"]}  # fmt: skip


def _figure(train_record: dict) -> dict:
    """The kept policy's true return (the final policy's without PPO tries) and its
    forward part, from a train record."""
    ev = train_record.get("eval_selected") or train_record["eval"]
    out = {"true_return": round(ev["true_mean"], 1)}
    fwd = (ev.get("true_parts") or {}).get("reward_forward")
    if fwd:
        out["forward_return"] = round(statistics.fmean(fwd), 1)
    return out


def _default_fit(config: dict) -> bool:
    from gym_drex import FitConfig

    default = FitConfig(seed=config.get("seed", 0)).to_dict()
    keys = [k for k in default if default[k] is not None]  # noise/offset resolve per env
    return config.get("preset") == "improved" and all(config.get(k) == default[k] for k in keys)


def _rel(path: Path) -> str:
    return os.path.relpath(path.resolve(), ROOT)


def evidence(card: dict, rows_files: list[Path], records: list[Path]) -> dict:
    """The ``evidence`` entry of ``card`` from grid rows and train records.

    Example:
        >>> card = {"env_id": "Hopper-v5", "sha256": "x", "metrics": {"demo_mean_return": 1.0},
        ...         "train": {"ppo": "sb3", "ppo_tries": 1, "timesteps": 10}}
        >>> evidence(card, [], [])["fresh_fits"]
        []
    """
    want = {k: card["train"][k] for k in ("ppo", "ppo_tries", "timesteps")}
    out = {"demonstrator_return": card["metrics"]["demo_mean_return"], "train": want,
           "fresh_fits": [], "bundled": [], "oracle": []}  # fmt: skip
    for path in rows_files:
        rows = {}  # a cell recorded twice (a superseded row) counts once: the last
        for line in path.read_text().splitlines():
            row = json.loads(line)
            rows[(row.get("env_id"), row.get("variant"), row.get("seed"))] = row
        for row in rows.values():
            if row.get("env_id") != card["env_id"] or _settings(row["train"]) != want:
                continue
            entry = {"ppo_seed": row["train"]["seed"], **_figure(row["train"]),
                     "results": _rel(path)}  # fmt: skip
            if row["variant"] == "oracle":
                out["oracle"].append(entry)
            elif (row["variant"] == "improved" and row["seed"] >= FRESH_SEEDS_FROM
                  and _default_fit(row["fit"]["config"])):  # fmt: skip
                out["fresh_fits"].append({"fit_seed": row["seed"], **entry})
    for path in records:
        rec = json.loads(path.read_text())
        if (rec.get("reward_card") or {}).get("sha256") == card["sha256"] and (
                _settings(rec) == want):  # fmt: skip
            out["bundled"].append({"ppo_seed": rec["seed"], **_figure(rec),
                                   "results": _rel(path)})  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", help="a folder name under models/, e.g. walker2d")
    p.add_argument("--rows", nargs="*", default=[], type=Path, help="grid results (.jsonl)")
    p.add_argument("--records", nargs="*", default=[], type=Path,
                   help="`gym-drex train` records (.json) on the shipped model")
    p.add_argument("--write", action="store_true", help="write the evidence into card.json")
    args = p.parse_args(argv)
    card_path = ROOT / "models" / args.model / "card.json"
    card = json.loads(card_path.read_text())
    ev = evidence(card, args.rows, args.records)
    print(json.dumps(ev, indent=1))
    if args.write:
        card["evidence"] = ev
        tmp = card_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(card, indent=2) + "\n")
        os.replace(tmp, card_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
