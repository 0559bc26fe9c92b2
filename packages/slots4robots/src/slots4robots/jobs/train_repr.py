"""Representation training on a dataset's frames (tools/train_repr.py).

The tool's help says what it does; this module is its body, importable: the pipeline
(slots4robots.reproduce) calls ``main`` with an ``Args`` of its own.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from push_env.data import DemoDataset, open_demos
from slot_repr.autoencoder import AutoencoderConfig
from slot_repr.checkpoint import plan_run
from slot_repr.moco import MoCoConfig
from slot_repr.registry import config_name
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.training import RUN_FILES, TrainConfig, train
from slots4robots.cli import StepBar
from slots4robots.frames import dataset_frames
from slots4robots.run_lock import run_lock

ModelConfig = (Annotated[SlotAttentionConfig, tyro.conf.subcommand("slot")]
               | Annotated[AutoencoderConfig, tyro.conf.subcommand("ae")]
               | Annotated[MoCoConfig, tyro.conf.subcommand("moco")])


@dataclass
class Args:
    data: Path
    """Demonstration dataset folder (tools/collect_demos.py)."""
    model: tyro.conf.OmitArgPrefixes[ModelConfig]
    """The model to train, a subcommand with its own options: slot, ae or moco."""
    out: Path = Path("runs/repr")
    """Run folder: checkpoints, metrics.jsonl, mask pictures."""
    num_episodes: int | None = None
    """Use only the first this many episodes (before the held-out split)."""
    heldout: float = 0.1
    """Fraction of the episodes (the last ones) held out for evaluation."""
    frame_cache: Path | None = None
    """Folder of the frames as training reads them (resized, uncompressed: written once per
    episode set and size, then read a batch at a time; default DATA/frame_cache)."""
    resume: bool = False
    """Continue the run in --out from its newest intact checkpoint."""
    overwrite: bool = False
    """Start over in an --out that holds a run (its checkpoints, metrics, pictures go)."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Optimisation, schedule, checkpoints and evaluation."""


def main(args: Args):
    plan_run(args.out, args.resume, args.overwrite, RUN_FILES)  # refuse before loading data
    ds = open_demos(args.data)
    if args.num_episodes is not None:
        ds = ds.select(first=args.num_episodes)
    split = ds.split(test_fraction=args.heldout)  # the probes' test episodes, same fraction
    train_ds, eval_ds = split.train, split.test
    model_config = args.model
    name = config_name(model_config)
    size = model_config.image_size
    cache = args.frame_cache
    train_frames = dataset_frames(train_ds, cache, size)
    eval_frames = dataset_frames(eval_ds, cache, size)
    segmentation = dataset_frames(eval_ds, cache, size, ids=True) \
        if eval_ds.has_segmentation else None
    layout = ds.segmentation_ids
    object_ids = np.array([layout[b] for b in ds.block_names])  # frames with >= 2 blocks count
    print(f"{name}: {len(train_frames)} training frames ({train_ds.num_episodes} "
          f"episodes), {len(eval_frames)} held-out, image {size}")
    data = {"path": str(args.data), "env_id": ds.env_id, "image_size": list(ds.image_size),
            "episode_seeds": _digest(ds), "split": split.record()}
    # Taken once the data is in, so a refused dataset leaves no --out behind; train() looks
    # at the folder again under it. Under torchrun the ranks are one run: rank 0 holds it.
    lock = run_lock(args.out, "train_repr") if int(os.environ.get("RANK", "0")) == 0 \
        else contextlib.nullcontext()
    with lock, StepBar(args.train.steps, f"train {name}") as progress:
        return train(model_config, args.train, args.out, train_frames, eval_frames,
                     segmentation, object_ids, resume=args.resume, overwrite=args.overwrite,
                     progress=progress, data=data)


def _digest(ds: DemoDataset) -> str:
    """Which episodes the frames come from (their seeds), so a resume on another dataset of
    the same size is refused; the path may change (a moved folder)."""
    return hashlib.sha256(ds.episode_seeds.astype("<i8").tobytes()).hexdigest()[:16]
