"""A trained Slot Attention checkpoint with another way of reading whole frames.

    uv run tools/set_inference.py --run runs/slot-bp4-crop32 --out results/slot-cpu/bp4 \
        --inference tiled

Inference settings (inference, posterior_sigma, tile_segments, tile_merge_iou, tile_stride,
read_bf16) change how masks and probe inputs are read, not the weights: the new checkpoint in
OUT has the same weights (a copy, or with --share-weights read from the source's files) and
training record, the new settings, and the checkpoint it came from ("inference_from").
Every tool that loads an encoder (tools/slot_binding.py, tools/eval_localization.py, the
wrappers) then reads it that way. OUT gets a checkpoint folder of the same step and a
latest.json; an OUT that holds checkpoints not made from the same source is refused.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import tyro

from slot_repr.checkpoint import (
    check_derived_out,
    load_model,
    model_state,
    read_config,
    resolve_checkpoint,
    save_checkpoint,
)
from slot_repr.slot_autoencoder import SlotAttentionConfig, SlotReading, with_reading
from slots4robots.cli import run_tool


@dataclass
class Args:
    run: Path
    """Slot Attention run folder (its latest checkpoint) or checkpoint folder."""
    out: Path
    """Folder of the new checkpoint (a run folder: step_N/ and latest.json)."""
    reading: tyro.conf.OmitArgPrefixes[SlotReading] = dataclasses.field(
        default_factory=lambda: SlotReading(inference="tiled"))
    """The reading (slot_repr.SlotReading): tiled merges tiles of the training crop (a model
    trained with train_crop), fast reads them in one pass without the decoder."""
    share_weights: bool = False
    """OUT's checkpoint reads its weights from --run's files (weights_from: no copy),
    for a source kept beside it, e.g. both committed; without it OUT holds its own copy (a
    source under runs/ may go)."""


def main(args: Args) -> Path:
    source = resolve_checkpoint(args.run)
    model, record = load_model(source)
    if not isinstance(model.config, SlotAttentionConfig):
        raise ValueError(f"{source} holds a {record['model']} model: only Slot Attention "
                         "reads frames in tiles")
    check_derived_out(args.out, source)
    model = with_reading(model, dataclasses.asdict(args.reading))
    config = model.config
    keep = {k: v for k, v in record.items()
            if k not in ("format_version", "model", "model_config", "step", "optimizer",
                         "weights_from")}
    path = save_checkpoint(args.out, model, record["step"],
                           extra={**keep, "inference_from": str(source)},
                           weights_from=_shared(source, model) if args.share_weights else None)
    r = config.reading
    print(f"{path}: {source}'s weights, inference {r.inference}, posterior sigma "
          f"{r.posterior_sigma}"
          + (f" (segments {r.tile_segments}, merge IoU {r.tile_merge_iou})"
             if r.inference != "whole" else "")
          + (", bfloat16" if r.read_bf16 else ""))
    return path


def _shared(source: Path, model) -> Path:
    """The checkpoint nearest ``source`` along its ``weights_from`` chain that holds no weights
    ``model`` lacks (a reading without the mask head reads the model the head was added to)."""
    own = set(model.state_dict())
    checkpoint = source
    while not set(model_state(checkpoint)) <= own:
        base = read_config(checkpoint).get("weights_from")
        if base is None:
            raise ValueError(f"{source} holds weights the {model.config.reading.inference} "
                             f"reading drops, and is made from no checkpoint without them: "
                             f"drop --share-weights")
        checkpoint = (checkpoint / base).resolve()
    return checkpoint


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
