"""IBC / MSE policy training on a dataset (tools/train_policy.py).

The tool's help says what it does; this module is its body, importable: the pipeline
(slots4robots.reproduce) calls ``main`` with an ``Args`` of its own.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from tqdm import tqdm

from ibc_policy import (
    NetworkConfig,
    PolicyConfig,
    PolicyData,
    RunExistsError,
    SamplerConfig,
    SettingsChangedError,
    TrainConfig,
    summarise,
    train,
)
from ibc_policy.config import MAX_IMAGE_SIDE
from ibc_policy.networks import check_network_size
from ibc_policy.training import check_run_folder
from push_env.collect import evaluation_seed
from push_env.data import DemoDataset, open_demos
from slots4robots.envs import env_record
from slots4robots.goal_labels import GoalLabels, gt_goal_tokens, read_goal_labels
from slots4robots.inputs import (
    Evaluator,
    Representation,
    TokenFrame,
    describe_policy,
    encoding_record,
    frozen_features,
    policy_data,
    policy_inputs,
)
from slots4robots.run_lock import run_lock

if TYPE_CHECKING:
    from slot_repr.wrappers import FrozenFeatures


@dataclass(frozen=True)
class NetworkOptions(NetworkConfig):
    """The policy's networks (ibc_policy.NetworkConfig, IBC's settings but the image
    encoder) and what this tool hands them."""

    image_encoder: Literal["spatial", "convmaxpool"] = "spatial"
    """images: spatial (CoordConv, keypoints and a goal query over positions: reads where the
    goal block is) or convmaxpool (IBC's and the paper's, ending in an average pool)."""
    goal_object: bool = False
    """Also feed the goal block's own input, gathered by the target: state, its entries (xy,
    sin and cos of yaw) beside the state vector; rgb+gtseg, its GT mask as one more channel."""


@dataclass(frozen=True)
class Args:
    data: Path
    """Demonstration dataset (tools/collect_demos.py)."""
    out: Path
    """Run folder."""
    representation: Representation = "rgb"
    """What the policy reads: state, rgb, rgb+gtseg, slot, rgb+slot, ae, rgb+ae, moco or
    slot-tokens."""
    encoder: Path | None = None
    """The frozen encoder (slot_repr run folder or checkpoint) of slot/ae/moco inputs."""
    feature_size: tuple[int, int] | Literal["native", "frame"] = (24, 48)
    """Size of the frozen features: (h, w), the encoder's own ("native") or the frame's."""
    cache: Path | None = None
    """Feature cache folder (default: DATA/feature_cache)."""
    tile_segments: int | None = None
    """slot-tokens: tokens a frame is read into (the largest segments; the smallest beyond
    are merged into one), instead of the representation's default."""
    tile_merge_colour: float | None = None
    """slot-tokens: tile slots merge into one segment only when also their mean colours are
    closer than this (RGB in [0, 1]; slot_repr's SlotReading.tile_merge_colour); default:
    the representation's (no colour gate)."""
    token_inference: Literal["fast", "fast-head"] | None = None
    """slot-tokens: how each tile's masks are drawn: fast (its attention, sharpened by the
    colours) or fast-head (the encoder's mask head: a checkpoint of tools/train_mask_head.py);
    default: the representation's (fast)."""
    tile_stride: int | None = None
    """slot-tokens: pixels between neighbouring tiles (default: half the crop)."""
    goal_pick_labels: GoalLabels = "none"
    """slot-tokens with --train.goal-pick-weight: where the goal heads' labels come from (gt:
    the GT segmentation under each token, a privileged row; file: --goal-pick-file;
    slots4robots.goal_labels)."""
    goal_pick_file: Path | None = None
    """With --goal-pick-labels file: a .npy of bool [steps, tokens], one row per step of
    the training episodes (what made it decides what the row may be called)."""
    token_frame: TokenFrame = "image"
    """slot-tokens: where each token's position is read: in the frame (image), on the board in
    metres (board, through the fixed camera's calibration) or on the board from the effector
    (effector)."""
    encode_workers: int = 1
    """Processes that encode the dataset into the feature cache when it is not there yet
    (one thread each)."""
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


@contextlib.contextmanager
def _flag_names(args: Args) -> Iterator[None]:
    """The library's folder refusals, told with this tool's flags."""
    try:
        yield
    except RunExistsError:
        raise ValueError(f"{args.out} already holds a training run; pass --resume (continue "
                         f"it) or --overwrite (start over)") from None
    except SettingsChangedError as err:
        raise ValueError(f"{args.out} was trained with other settings "
                         f"({', '.join(err.changed)}); use another --out, or --overwrite to "
                         f"start over") from None


def _check(args: Args, main_rank: bool) -> list[int]:
    """Refuse bad values before any data is read or file made; the periodic evaluation
    seeds (none on a DDP rank other than 0, which neither evaluates nor looks at --out)."""
    args.network.validate()
    if args.tile_segments is not None and args.tile_segments < 1:
        raise ValueError(f"--tile-segments must be >= 1, got {args.tile_segments}")
    if args.tile_stride is not None and args.tile_stride < 1:
        raise ValueError(f"--tile-stride must be >= 1, got {args.tile_stride}")
    labelled = args.goal_pick_labels != "none"
    if labelled != (args.train.goal_pick_weight > 0):
        raise ValueError(f"--train.goal-pick-weight > 0 and --goal-pick-labels go together, "
                         f"got {args.train.goal_pick_weight} and {args.goal_pick_labels}")
    if labelled and args.representation != "slot-tokens":
        raise ValueError(f"--goal-pick-labels labels slot tokens, got --representation "
                         f"{args.representation}")
    if (args.goal_pick_labels == "file") != (args.goal_pick_file is not None):
        raise ValueError(f"--goal-pick-file and --goal-pick-labels file go together, got "
                         f"{args.goal_pick_file} and {args.goal_pick_labels}")
    if args.goal_pick_file is not None and not args.goal_pick_file.is_file():
        raise ValueError(f"--goal-pick-file {args.goal_pick_file} is not a file")
    if args.tile_merge_colour is not None and args.tile_merge_colour <= 0:
        raise ValueError(f"--tile-merge-colour must be > 0, got {args.tile_merge_colour}")
    if args.token_frame != "image" and args.representation != "slot-tokens":
        raise ValueError(f"--token-frame {args.token_frame} is for --representation "
                         f"slot-tokens, got {args.representation}")
    if args.encode_workers < 1:
        raise ValueError(f"--encode-workers must be >= 1, got {args.encode_workers}")
    if args.eval_episodes < 0 or args.eval_workers < 1:
        raise ValueError(f"need --eval-episodes >= 0 and --eval-workers >= 1, got "
                         f"{args.eval_episodes} and {args.eval_workers}")
    if bool(args.eval_episodes) != bool(args.train.eval_every):
        raise ValueError(f"--eval-episodes {args.eval_episodes} and --train.eval-every "
                         f"{args.train.eval_every} go together: periodic evaluations need "
                         f"both > 0 (or both 0 for none)")
    if isinstance(args.feature_size, tuple) and not all(
            0 < n <= MAX_IMAGE_SIDE for n in args.feature_size):
        raise ValueError(f"--feature-size sides must be in 1..{MAX_IMAGE_SIDE}, got "
                         f"{args.feature_size[0]} {args.feature_size[1]}")
    if args.resume and args.overwrite:
        raise ValueError("choose --resume or --overwrite, not both")
    seeds = [evaluation_seed(args.eval_seed, i) for i in range(args.eval_episodes)]
    if not main_rank:
        return []
    with _flag_names(args):
        check_run_folder(args.out, args.resume, args.overwrite)
    return seeds


def main(args: Args) -> None:
    main_rank = int(os.environ.get("RANK", 0)) == 0  # DDP: rank 0 writes, the others train
    seeds = _check(args, main_rank)
    ds = open_demos(args.data)
    if args.num_episodes is not None:
        if not 0 < args.num_episodes <= ds.num_episodes:
            raise ValueError(f"--num-episodes must be in 1..{ds.num_episodes} ({args.data} "
                             f"holds {ds.num_episodes}), got {args.num_episodes}")
        ds = ds.select(first=args.num_episodes)
    if args.goal_pick_labels == "gt" and not ds.has_segmentation:
        raise ValueError(f"--goal-pick-labels gt reads the GT segmentation: {args.data} has "
                         f"no GT segmentation (collect it with --segmentation)")
    reading = {key: value for key, value in (("tile_segments", args.tile_segments),
                                             ("tile_merge_colour", args.tile_merge_colour),
                                             ("inference", args.token_inference),
                                             ("tile_stride", args.tile_stride))
               if value is not None} or None
    encoding = encoding_record(args.representation, args.encoder, ds,
                               None if args.feature_size == "frame" else args.feature_size,
                               reading)
    features = encoding and frozen_features(encoding, args.train.device)
    inputs = policy_inputs(args.representation, ds, features, args.token_frame)
    if not args.network.goal_object:
        inputs.pop("goal_slice", None)
        inputs.pop("goal_channel", None)
    config = PolicyConfig.build(args.network, **inputs)
    check_network_size(config)
    with run_lock(args.out, "train_policy") if main_rank else contextlib.nullcontext():
        _train(args, ds, config, features, encoding, seeds)


def _train(args: Args, ds: DemoDataset, config: PolicyConfig, features: FrozenFeatures | None,
           encoding: dict | None, seeds: list[int]) -> None:
    """Read the data (encoding it once) and train into --out."""
    with tqdm(desc="encoding", unit="frame", disable=not features) as b:
        data, key = policy_data(ds, config, features, encoding, args.cache, b.update,
                                args.encode_workers)
    labels: dict = {}
    if args.goal_pick_labels != "none":
        tokens = data.observations[features.key]
        if args.goal_pick_labels == "gt":
            goal = gt_goal_tokens(ds, tokens, data.observations["target"])
        else:
            goal, digest = read_goal_labels(args.goal_pick_file, tokens.shape[:2])
            labels = {"goal_pick_file": str(args.goal_pick_file), "goal_pick_sha256": digest}
        data = PolicyData(data.observations, data.actions, data.episode, goal)
        labels = {"goal_pick_labels": args.goal_pick_labels, **labels}
    dataset = {"path": str(args.data), "env_id": ds.env_id, "episodes": ds.num_episodes,
               "representation": args.representation, **labels}
    extra = {"dataset": dataset, **({"encoding": {**encoding, "cache_key": key}}
                                    if encoding else {})}

    with contextlib.ExitStack() as closing:  # the workers stop at once after an error
        evaluate = None
        if seeds:
            evaluator = closing.enter_context(Evaluator(
                ds.env_id, ds.image_size if features else config.image_size, config.keys,
                False, min(args.eval_workers, args.eval_episodes), features))

            def evaluate(policy):
                return summarise(evaluator(policy, seeds))

        bar = closing.enter_context(tqdm(total=args.train.steps,
                                         desc=f"{args.representation} -> {args.out}",
                                         unit="step"))
        board = _tensorboard(args.out)
        if board is not None:
            closing.callback(board.close)

        def on_metrics(line: dict) -> None:
            bar.n = line["step"]
            shown = {k.split("/")[-1]: f"{v:.3g}" for k, v in line.items()
                     if k in ("train/loss", "eval/success_rate")}
            bar.set_postfix(shown, refresh=True)
            if board is not None:
                for k, v in line.items():
                    if k != "step":
                        board.add_scalar(k, v, line["step"])

        with _flag_names(args):
            train(config, args.train, data, args.out, sampler=args.sampler, evaluate=evaluate,
                  resume=args.resume, overwrite=args.overwrite, extra=extra,
                  on_metrics=on_metrics)
        describe_policy(args.out, env_record(ds.env_id, ds.image_size, args.representation),
                        extra.get("encoding"))
    print(f"{args.out}: trained {args.train.steps} steps on {data.num_episodes} episodes "
          f"({len(data)} steps) of {args.data}")
