"""Variants of the cpu preset's action-prediction runs (Table V), measured one by one.

    uv run results/reproduce-cpu/action_variants/variants.py NAME [NAME ...] [--threads N]

Each NAME is a variant below: a representation, a fraction of the training episodes and
changes to the preset's network or training. It is trained and scored exactly as the
preset's action item (slots4robots.reproduce.action: the same split, steps, seed and held-out
score) on the dataset and encoder of `runs/reproduce-cpu` (the cpu job must have collected
them), in `runs/action-variants/NAME`; a rerun resumes or reads the finished result.
Results are appended to `results.jsonl` beside this file (one line a variant, the last one
wins) and the table of all of them is printed.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from slots4robots.reproduce import stages
from slots4robots.reproduce.action import action_prediction
from slots4robots.reproduce.presets import cpu

ROOT = Path(__file__).resolve().parents[3]

RUN = ROOT / "runs" / "reproduce-cpu"
OUT = ROOT / "runs" / "action-variants"
RESULTS = Path(__file__).with_name("results.jsonl")
FRACTIONS = {"f16": 0.0625, "f8": 0.125, "f4": 0.25, "f2": 0.5, "f1": 1.0}
CHANGES = {
    # name: (network changes, training changes)
    "base": ({}, {}),
    "shift4": ({}, {"augment_shift": 4}),
    "shift2": ({}, {"augment_shift": 2}),
    "film-kp": ({"goal_film": True, "keypoints": True}, {}),
    "film-kp-shift4": ({"goal_film": True, "keypoints": True}, {"augment_shift": 4}),
    "film-kp-shift2": ({"goal_film": True, "keypoints": True}, {"augment_shift": 2}),
}
"""Recipes: a variant is REPRESENTATION-FRACTION-RECIPE, e.g. rgb-f16-shift4."""


def parse(name: str) -> tuple[str, float, dict, dict]:
    try:
        representation, fraction, recipe = name.split("-", 2)
        network, train = CHANGES[recipe]
        return representation.replace("_", "+"), FRACTIONS[fraction], network, train
    except (ValueError, KeyError):
        raise SystemExit(f"error: {name!r} is not REPRESENTATION-FRACTION-RECIPE with a "
                         f"fraction of {list(FRACTIONS)} and a recipe of {list(CHANGES)} "
                         f"(rgb_slot for rgb+slot)") from None


def run(name: str) -> dict:
    representation, fraction, network, train = parse(name)
    config = cpu()
    ctx = stages.Context(config, RUN, None)
    data = ctx.path(stages.datasets(ctx)["policy"], "data")
    if not data.is_dir():
        raise SystemExit(f"error: {data} is missing: run the cpu job's collect stage first")
    encoder = stages.policy_encoder(ctx, representation)
    a = config.action
    start = time.perf_counter()
    result = action_prediction(
        OUT / name, root=OUT / name, data=data, representation=representation,
        encoder=encoder and ctx.path(encoder, "run"), fraction=fraction, heldout=a.heldout,
        network=replace(a.network, **network), train=replace(a.train, **train),
        feature_size=config.policy.training.feature_size, seed=0, device="cpu")
    return {"variant": name, "network": network, "train": train, **result,
            "wall_s": round(time.perf_counter() - start, 1)}


def table() -> str:
    rows = {}
    for line in RESULTS.read_text().splitlines() if RESULTS.exists() else []:
        row = json.loads(line)
        rows[row["variant"]] = row
    lines = ["| variant | train episodes | MSE cm² | mean predictor | s |", "|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['train_episodes']} | {r['mse_cm2']:.2f} | "
              f"{r['mean_prediction_mse_cm2']:.2f} | {r['wall_s']:.0f} |"
              for r in sorted(rows.values(), key=lambda r: r["variant"])]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="+")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    for name in args.names:
        parse(name)  # every name checked before the first run starts
    import torch
    torch.set_num_threads(args.threads)
    for name in args.names:
        result = run(name)
        with open(RESULTS, "a") as f:
            f.write(json.dumps(result) + "\n")
        print(f"{name}: {result['mse_cm2']:.3f} cm2", flush=True)
    print(table())


if __name__ == "__main__":
    main()
