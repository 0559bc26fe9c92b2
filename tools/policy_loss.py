"""A trained policy's loss on demonstrations, as in training but without augmentation: the
InfoNCE over uniform counter-examples (and how often the demonstrated action scores best)
for IBC, the action MSE for MSE policies. On held-out demonstrations beside the training
ones, it tells memorising from learning.

    uv run tools/policy_loss.py --policy runs/p29/rgb-gtseg-n1000-s0/checkpoint \
        --data data/bp8-64x128-heldout data/bp8-64x128 --num-episodes 30

Prints one JSON line per dataset. The counter-examples are drawn from --seed, the same ones
for every policy scored on the same data.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ibc_policy import SamplerConfig, TrainConfig
from ibc_policy.training import loss_fn
from push_env.data import open_demos
from slots4robots.cli import run_tool


@dataclass
class Args:
    policy: str
    """Run folder (its best/) or policy folder (best/, final/, checkpoint/)."""
    data: tuple[Path, ...]
    """Demonstration folders to score, each on its own line."""
    num_episodes: int | None = None
    """Score only the first N episodes of each (None: all)."""
    counter_examples: int = 64
    """Uniform counter-examples per step (IBC): chance InfoNCE is log(N + 1)."""
    batch_size: int = 64
    """Steps scored at a time."""
    seed: int = 0
    """Seed of the counter-examples."""
    device: str = "cpu"
    """Where to run (cpu, cuda)."""


def score(policy, data, counter_examples: int, batch_size: int, seed: int) -> dict:
    """Mean loss (and rank-1 rate, IBC) over every step of ``data`` (a PolicyData)."""
    config = TrainConfig(counter_examples=counter_examples, augment_shift=0, device="cpu")
    generator = torch.Generator().manual_seed(seed)
    totals: dict[str, float] = {}
    rows = np.arange(len(data))
    with torch.no_grad():
        for start in range(0, len(rows), batch_size):
            batch = rows[start:start + batch_size]
            _, metrics = loss_fn(policy, policy.network.encoder, data, batch, config,
                                 SamplerConfig(), generator, policy.device)
            for k, v in metrics.items():
                totals[k] = totals.get(k, 0.0) + v * len(batch)
    return {k.split("/")[-1]: v / len(rows) for k, v in totals.items()}


def main(args: Args) -> None:
    from slots4robots.inputs import load_predictor, policy_data

    if args.counter_examples < 1 or args.batch_size < 1:
        raise ValueError(f"need --counter-examples and --batch-size >= 1, got "
                         f"{args.counter_examples} and {args.batch_size}")
    if args.num_episodes is not None and args.num_episodes < 1:
        raise ValueError(f"--num-episodes must be >= 1, got {args.num_episodes}")
    datasets = [open_demos(path) for path in args.data]  # every path checked before work
    policy, _, _, _, features = load_predictor(args.policy, device=args.device)
    if features is not None:
        raise ValueError(f"{args.policy} reads a frozen encoder's features: this tool scores "
                         f"policies on frames, state and masks only")
    for path, ds in zip(args.data, datasets, strict=True):
        if args.num_episodes is not None:
            ds = ds.select(first=min(args.num_episodes, ds.num_episodes))
        data, _ = policy_data(ds, policy.config)
        result = score(policy, data, args.counter_examples, args.batch_size, args.seed)
        print(json.dumps({"policy": args.policy, "data": str(path),
                          "episodes": ds.num_episodes, "steps": len(data), **result}))


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
