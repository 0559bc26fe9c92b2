"""Train an IBC (or MSE baseline) policy on oracle demonstrations.

    uv run tools/train_policy.py --data data/bp1-64x128 --representation state \
        --num-episodes 1000 --out runs/ibc-state-bp1 --eval-episodes 50
    uv run tools/train_policy.py --data data/bp4-64x128 --representation slot \
        --encoder results/slot-bp4-cpu --out runs/ibc-slot-bp4

The first --num-episodes episodes of the dataset are used (deterministic prefixes, so 1000 of
a 3000-episode dataset are the same 1000 every time). With --eval-episodes N the policy is
rolled out every --train.eval-every steps on N configurations of evaluation seed
--eval-seed (1 by default, so the final evaluation with eval_policy.py --seed 0 is on other
configurations) and OUT/best keeps the best; OUT/final holds the last weights. A killed run
continues exactly with --resume; --overwrite starts over in the same --out. Metrics go to
OUT/metrics.jsonl (and TensorBoard when it is installed); evaluate with
eval_policy.py --policy OUT. Frozen-encoder representations (slot, rgb+slot, ae, rgb+ae,
moco) read --encoder's features at --feature-size, encoded once per dataset into --cache
(default DATA/feature_cache, float16, keyed by the encoder's bytes and the settings); the
encoder's path and sha256 are saved with the policy, which evaluates with the same encoding.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from _cli import run_tool
from _policy_inputs import (
    Evaluator,
    Representation,
    encoding_record,
    frozen_features,
    policy_data,
    policy_inputs,
    save_encoding,
)
from tqdm import tqdm

from ibc_policy import PolicyConfig, SamplerConfig, TrainConfig, summarise, train
from push_env.collect import evaluation_seed
from push_env.data import open_demos


@dataclass(frozen=True)
class NetworkOptions:
    """The policy's networks (IBC's settings by default)."""

    kind: Literal["ibc", "mse"] = "ibc"
    """ibc (implicit) or mse (explicit regression baseline)."""
    head_width: int = 1024
    """Dense ResNet head width."""
    head_blocks: int = 1
    """Residual blocks in the head."""
    encoder_channels: tuple[int, ...] = (32, 64, 128, 256)
    """ConvMaxpool channels, one [conv, ReLU, maxpool] stage each."""
    state_width: int = 256
    """Width of the state vector's embedding."""
    state_layers: int = 1
    """Hidden layers of the state vector's embedding (cheap: once per observation)."""
    goal_object: bool = False
    """Also feed the goal block's own input, gathered by the target: state, its entries (xy,
    sin and cos of yaw) beside the state vector; rgb+gtseg, its GT mask as one more channel."""
    goal_film: bool = False
    """images: condition each image-encoder stage on the target (FiLM), so the encoder can
    look for the goal block."""
    keypoints: bool = False
    """images: also read each encoder channel's expected position (spatial softmax)."""
    history: int = 2
    """Observations per decision."""
    use_effector: bool = False
    """Also read the effector xy."""
    action_norm: Literal["zscore", "minmax"] = "zscore"
    """Action normalisation."""


@dataclass(frozen=True)
class Args:
    data: Path
    """Demonstration dataset (tools/collect_demos.py)."""
    out: Path
    """Run folder."""
    representation: Representation = "rgb"
    """What the policy reads: state, rgb, rgb+gtseg, slot, rgb+slot, ae, rgb+ae or moco."""
    encoder: Path | None = None
    """The frozen encoder (slot_repr run folder or checkpoint) of slot/ae/moco inputs."""
    feature_size: tuple[int, int] | Literal["native", "frame"] = (24, 48)
    """Size of the frozen features: (h, w), the encoder's own ("native") or the frame's."""
    cache: Path | None = None
    """Feature cache folder (default: DATA/feature_cache)."""
    num_episodes: int | None = None
    """Train on the first this many episodes (default: all)."""
    network: NetworkOptions = field(default_factory=NetworkOptions)
    train: TrainConfig = field(default_factory=TrainConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    eval_episodes: int = 0
    """Configurations of each periodic rollout evaluation (0: none, keep the last weights)."""
    eval_seed: int = 1
    """Evaluation seed of the periodic evaluations (the final one should use another)."""
    eval_workers: int = 2
    """Env worker processes for the periodic evaluations."""
    resume: bool = False
    """Continue the run in --out exactly."""
    overwrite: bool = False
    """Start over in --out (removes only this run's files)."""


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tensorboard"))


def main(args: Args) -> None:
    ds = open_demos(args.data)
    if args.num_episodes is not None:
        if not 0 < args.num_episodes <= ds.num_episodes:
            raise ValueError(f"--num-episodes must be in 1..{ds.num_episodes} ({args.data} "
                             f"holds {ds.num_episodes}), got {args.num_episodes}")
        ds = ds.select(first=args.num_episodes)
    encoding = encoding_record(args.representation, args.encoder, ds,
                               None if args.feature_size == "frame" else args.feature_size)
    features = encoding and frozen_features(encoding, args.train.device)
    inputs = policy_inputs(args.representation, ds, features)
    if not args.network.goal_object:
        inputs.pop("goal_slice", None)
        inputs.pop("goal_channel", None)
    options = {k: v for k, v in vars(args.network).items() if k != "goal_object"}
    config = PolicyConfig(**options, **inputs)
    with tqdm(desc="encoding", unit="frame", disable=not features) as b:
        data, key = policy_data(ds, config, features, encoding, args.cache, b.update)
    dataset = {"path": str(args.data), "env_id": ds.env_id, "episodes": ds.num_episodes,
               "representation": args.representation}
    extra = {"dataset": dataset, **({"encoding": {**encoding, "cache_key": key}}
                                    if encoding else {})}

    evaluator = None
    evaluate = None
    if args.eval_episodes and int(os.environ.get("RANK", 0)) == 0:  # DDP: rank 0 evaluates
        seeds = [evaluation_seed(args.eval_seed, i) for i in range(args.eval_episodes)]
        evaluator = Evaluator(ds.env_id, ds.image_size if features else config.image_size,
                              config.keys, False, min(args.eval_workers, args.eval_episodes),
                              features)

        def evaluate(policy):
            return summarise(evaluator(policy, seeds))

    bar = tqdm(total=args.train.steps, desc=f"{args.representation} -> {args.out}",
               unit="step")
    board = _tensorboard(args.out)

    def on_metrics(line: dict) -> None:
        bar.n = line["step"]
        shown = {k.split("/")[-1]: f"{v:.3g}" for k, v in line.items()
                 if k in ("train/loss", "eval/success_rate")}
        bar.set_postfix(shown, refresh=True)
        if board is not None:
            for k, v in line.items():
                if k != "step":
                    board.add_scalar(k, v, line["step"])

    try:
        train(config, args.train, data, args.out, sampler=args.sampler, evaluate=evaluate,
              resume=args.resume, overwrite=args.overwrite, extra=extra, on_metrics=on_metrics)
        save_encoding(args.out, extra.get("encoding"))
    finally:
        bar.close()
        if evaluator is not None:
            evaluator.close()
        if board is not None:
            board.close()
    print(f"{args.out}: trained {args.train.steps} steps on {data.num_episodes} episodes "
          f"({len(data)} steps) of {args.data}")


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__, log_level=logging.INFO)
