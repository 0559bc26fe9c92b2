"""The action gain that gives an explicit policy's steps the demonstrator's length
(``ibc_policy.shrinkage_gain``), measured on the demonstrations the run was trained on: no
GT and no evaluation episode enter it. ``eval_policy.py --action-gain G`` then scores the
policy with its steps lengthened by G."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ibc_policy import shrinkage_gain
from ibc_policy.files import read_json_object
from push_env.data import open_demos
from slots4robots.inputs import find_encoding, load_predictor, policy_data


@dataclass(frozen=True)
class Args:
    policy: Path
    """A training run folder (its run.json names the dataset; its best/ or final/ acts)."""
    data: Path | None = None
    """The dataset (default: the one run.json names), of which the run's first episodes."""
    rows: int = 3000
    """Sampled steps the lengths are compared on."""
    seed: int = 0
    """Of that sample."""
    cache: Path | None = None
    """Feature cache folder (default: DATA/feature_cache)."""
    out: Path | None = None
    """JSON file for the gain and what it was measured on (default: print only)."""


def main(args: Args) -> float:
    run = args.policy / "run.json"
    if not run.is_file():
        raise ValueError(f"{args.policy} is not a training run folder (no run.json)")
    dataset = read_json_object(run).get("dataset") or {}
    path = args.data or Path(dataset.get("path", ""))
    ds = open_demos(path)
    episodes = int(dataset.get("episodes", ds.num_episodes))
    if episodes > ds.num_episodes:
        raise ValueError(f"{path} holds {ds.num_episodes} episodes; the run trained on "
                         f"{episodes}")
    ds = ds.select(first=episodes)
    policy, _, _, _, features = load_predictor(str(args.policy))
    data, _ = policy_data(ds, policy.config, features, find_encoding(str(args.policy)),
                          args.cache)
    gain = shrinkage_gain(policy, data, args.rows, args.seed)
    print(f"{args.policy}: shrinkage gain {gain:.4f} on {min(args.rows, len(data))} steps of "
          f"{episodes} episodes of {path}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"policy": str(args.policy), "gain": gain,
                                        "rows": args.rows, "seed": args.seed,
                                        "data": str(path), "episodes": episodes}, indent=1)
                            + "\n")
    return gain
