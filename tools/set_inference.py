"""A trained Slot Attention checkpoint with another way of reading whole frames.

    uv run tools/set_inference.py --run runs/slot-bp4-crop32 --out results/slot-cpu/bp4 \
        --inference tiled

Inference settings (inference, posterior_sigma, tile_segments, tile_merge_iou, tile_stride,
read_bf16) change how masks and probe inputs are read, not the weights: the new checkpoint in
OUT has the same weights and training record, the new settings, and the checkpoint it came from
("inference_from").
Every tool that loads an encoder (tools/slot_binding.py, tools/eval_localization.py, the
wrappers) then reads it that way. OUT gets a checkpoint folder of the same step and a
latest.json; an OUT that holds checkpoints not made from the same source is refused.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from slot_repr.checkpoint import (
    CheckpointError,
    load_model,
    read_config,
    resolve_checkpoint,
    save_checkpoint,
)
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slots4robots.cli import run_tool


@dataclass
class Args:
    run: Path
    """Slot Attention run folder (its latest checkpoint) or checkpoint folder."""
    out: Path
    """Folder of the new checkpoint (a run folder: step_N/ and latest.json)."""
    inference: Literal["whole", "tiled", "fast"] = "tiled"
    """whole: one pass over a frame; tiled: crops of the training size at half strides,
    merged (needs a model trained with train_crop); fast: the tiled reading in one pass, the
    tiles' attention maps as masks (for a model trained with crop_context)."""
    posterior_sigma: float = 0.0
    """0: the decoder's masks; > 0: the mixture's posterior given the observed colours,
    with a Gaussian likelihood of this std (slot_repr.SlotAttentionConfig.posterior_sigma)."""
    tile_segments: int = 64
    """Segments a tiled frame is padded to."""
    tile_merge_iou: float = 0.5
    """Overlap IoU above which two tiles' slots are one segment."""
    tile_stride: int | None = None
    """Pixels between neighbouring tiles (None: half the crop)."""
    read_bf16: bool = False
    """fast: run phi, the projections and the attention under bfloat16 autocast."""


def _source_of(checkpoint: Path) -> str | None:
    """The checkpoint this tool made ``checkpoint`` from (None: not made by it)."""
    try:
        return read_config(checkpoint).get("inference_from")
    except CheckpointError:
        return None


def main(args: Args) -> Path:
    source = resolve_checkpoint(args.run)
    model, record = load_model(source)
    if not isinstance(model.config, SlotAttentionConfig):
        raise ValueError(f"{source} holds a {record['model']} model: only Slot Attention "
                         "reads frames in tiles")
    config = dataclasses.replace(model.config, inference=args.inference,
                                 posterior_sigma=args.posterior_sigma,
                                 tile_segments=args.tile_segments,
                                 tile_merge_iou=args.tile_merge_iou,
                                 tile_stride=args.tile_stride, read_bf16=args.read_bf16)
    others = [p.name for p in args.out.glob("step_*")
              if p.is_dir() and _source_of(p) != str(source)]
    if args.out.resolve() == source.parent.resolve() or others:
        raise ValueError(f"{args.out} is the source run or holds checkpoints not made from "
                         f"{source} ({others}): give a new folder")
    model.config = config
    keep = {k: v for k, v in record.items()
            if k not in ("format_version", "model", "model_config", "step", "optimizer")}
    path = save_checkpoint(args.out, model, record["step"],
                           extra={**keep, "inference_from": str(source)})
    print(f"{path}: {source}'s weights, inference {config.inference}, posterior sigma "
          f"{config.posterior_sigma}"
          + (f" (segments {config.tile_segments}, merge IoU {config.tile_merge_iou})"
             if config.inference != "whole" else "")
          + (", bfloat16" if config.read_bf16 else ""))
    return path


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
