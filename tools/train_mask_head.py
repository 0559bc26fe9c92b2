"""Train a crop-trained Slot Attention model's mask head: its fast reading with masks as sharp
as its tiled reading's (slot_repr.mask_head).

    uv run tools/train_mask_head.py --run results/slot-cpu/bp8 --data runs/bp8-96-train \
        --out runs/bp8-head

The head learns, on the tiles of --frames evenly spaced frames of the first --episodes episodes
of --data (area-resized to the model's size, as the encodings read them; no segmentation
needed), to label each pixel as the model's own tiled reading labels it (the decoder's mixture
posterior of the same slots: self-supervised). OUT gets a checkpoint of the same step that
holds the head's weights and reads the source's for the rest (weights_from: the source must
stay where it is), read with inference fast-head (the source's other reading settings kept),
metrics.jsonl (the head's loss) and, in its config, the agreement with the teacher on the
frames held out from that training (the last tenth) beside the colour posterior's. Like
tools/set_inference.py, an OUT holding checkpoints not made from the same source is refused.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import tyro

from push_env.data import open_demos
from slot_repr.checkpoint import (
    check_derived_out,
    load_model,
    replacing,
    resolve_checkpoint,
    save_checkpoint,
)
from slot_repr.encoding import resize_frames
from slot_repr.mask_head import MaskHeadTraining, agreement, teacher_tiles, train_mask_head
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slots4robots.cli import run_tool


@dataclass
class Args:
    run: Path
    """A crop-trained Slot Attention run folder (its latest checkpoint) or checkpoint."""
    data: Path
    """Dataset whose frames the head is trained on (at the model's frame size)."""
    out: Path
    """Folder of the new checkpoint (a run folder: step_N/ and latest.json)."""
    episodes: int = 16
    """Episodes of --data the frames are drawn from (the first ones)."""
    training: tyro.conf.OmitArgPrefixes[MaskHeadTraining] = dataclasses.field(
        default_factory=MaskHeadTraining)
    threads: int = 1
    """torch threads."""


def _frames(data: Path, episodes: int, count: int, size: tuple[int, int]) -> np.ndarray:
    ds = open_demos(data)
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    frames = ds.select(first=min(episodes, ds.num_episodes)).frames()
    if len(frames) < count:
        raise ValueError(f"--frames {count}: the first {episodes} episodes of {data} hold "
                         f"{len(frames)} frames")
    # frames of another size are read as the encodings read them: area-resized to the model's
    return resize_frames(frames[np.linspace(0, len(frames) - 1, count).astype(int)], size)


def main(args: Args) -> Path:
    torch.set_num_threads(args.threads)
    source = resolve_checkpoint(args.run)
    model, record = load_model(source)
    c = model.config
    if not isinstance(c, SlotAttentionConfig) or c.training.train_crop is None:
        raise ValueError(f"{source} is not a crop-trained Slot Attention model (a mask head "
                         "reads the tiles of one)")
    check_derived_out(args.out, source)
    frames = _frames(args.data, args.episodes, args.training.frames, tuple(c.image_size))
    model.eval().requires_grad_(False)
    start = time.perf_counter()
    held = len(frames) - max(1, len(frames) // 10)
    sigma = args.training.teacher_sigma
    tiles, unseen = (teacher_tiles(model, part, sigma) for part in (frames[:held], frames[held:]))
    print(f"{len(tiles)} tiles of {held} frames labelled by the tiled reading in "
          f"{time.perf_counter() - start:.0f} s", flush=True)
    head, log = train_mask_head(tiles, args.training, progress=lambda step, loss: print(
        f"step {step}: cross-entropy {loss:.4f}", flush=True))
    figures = {"colour_posterior": agreement(None, unseen), "mask_head": agreement(head, unseen)}
    read = type(model)(c.with_reading(inference="fast-head"))
    state = model.state_dict()
    state.update({f"mask_head.{k}": v for k, v in head.state_dict().items()})
    read.load_state_dict(state)
    keep = {k: v for k, v in record.items()
            if k not in ("format_version", "model", "model_config", "step", "optimizer")}
    mask_head = {"data": str(args.data), "episodes": args.episodes,
                 "training": dataclasses.asdict(args.training),
                 "agreement_held_out": figures, "seconds": time.perf_counter() - start}
    path = save_checkpoint(args.out, read, record["step"], weights_from=source,
                           extra={**keep, "inference_from": str(source), "mask_head": mask_head})
    with replacing(args.out / "metrics.jsonl") as f:
        f.writelines(json.dumps(m) + "\n" for m in log)
    print(f"{path}: {source}'s weights and a mask head; on the held-out tenth of the frames "
          f"{figures['mask_head']:.1%} of tile pixels take the tiled reading's label "
          f"(colour posterior {figures['colour_posterior']:.1%})")
    return path


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
