"""Train Slot Attention on generated sprites, a dataset whose answer is known (FG-ARI vs GT).

    uv run tools/train_sprites.py --out runs/slot-sprites --train.steps 4000
    uv run tools/plot_metrics.py --run runs/slot-sprites --out runs/slot-sprites/curve.png

The frames (slot_repr.sprites: 2-5 coloured squares, circles, triangles and diamonds of
6-14 px on black, 32x32 by default) are generated from --seed, the held-out ones from
another seed, so the run needs no dataset. The model is SlotAttentionAutoEncoder with the
paper's settings (learned fixed slots, 64 channels, 3 iterations) at K = the most sprites
in a frame + 1. OUT/metrics.jsonl logs the held-out loss and FG-ARI (every frame holds >= 2
sprites) with the training speed, so the curve can be read against minutes, and
OUT/baseline.json the FG-ARI of K fixed regions on the same frames (the trivial partition to
read it beside); --resume and --overwrite work as in train_repr.py.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from slot_repr.checkpoint import plan_run, write_json
from slot_repr.metrics import fg_ari, region_masks
from slot_repr.slot_autoencoder import SlotAttentionConfig
from slot_repr.sprites import SpriteConfig, make_sprites
from slot_repr.training import RUN_FILES, TrainConfig, train
from slots4robots.cli import StepBar, run_tool


@dataclass
class Args:
    out: Path = Path("runs/slot-sprites")
    """Run folder: checkpoints, metrics.jsonl, mask pictures."""
    sprites: SpriteConfig = field(default_factory=SpriteConfig)
    """What a frame holds (its image_size sets the model's)."""
    num_frames: int = 20000
    """Training frames (drawn from --seed; the --train.eval-frames held-out ones from
    --seed + 1)."""
    seed: int = 0
    """Seed of the training frames (the held-out ones: seed + 1)."""
    model: SlotAttentionConfig = field(default_factory=lambda: SlotAttentionConfig(
        image_size=(32, 32), decoder_grid=(8, 8)))
    """Slot Attention settings; image_size and num_slots follow --sprites."""
    train: TrainConfig = field(default_factory=lambda: TrainConfig(eval_every=250,
                                                                   image_every=1000))
    """Optimisation, schedule, checkpoints and evaluation."""
    resume: bool = False
    """Continue the run in --out from its newest intact checkpoint."""
    overwrite: bool = False
    """Start over in an --out that holds a run."""


def main(args: Args):
    if args.num_frames < 1:
        raise ValueError(f"--num-frames must be >= 1, got {args.num_frames}")
    plan_run(args.out, args.resume, args.overwrite, RUN_FILES)  # refuse before generating
    size = args.sprites.image_size
    model = replace(args.model, image_size=(size, size), num_slots=args.sprites.num_slots)
    train_frames, _ = make_sprites(args.num_frames, args.sprites, seed=args.seed)
    eval_frames, eval_ids = make_sprites(args.train.eval_frames, args.sprites, seed=args.seed + 1)
    baseline = {"fixed_regions_fg_ari": float(fg_ari(eval_ids, np.broadcast_to(
        region_masks(model.num_slots, size, size), (len(eval_ids), model.num_slots, size, size)
    )).mean()), "num_slots": model.num_slots, "eval_frames": len(eval_frames)}
    print(f"sprites: {len(train_frames)} training frames, {len(eval_frames)} held-out, "
          f"{size}x{size}, K={model.num_slots}; {model.num_slots} fixed regions score FG-ARI "
          f"{baseline['fixed_regions_fg_ari']:.3f} there (OUT/baseline.json)")
    with StepBar(args.train.steps, f"slot on sprites -> {args.out}") as progress:
        model = train(model, args.train, args.out,
                     train_frames, eval_frames, eval_ids, resume=args.resume,
                     overwrite=args.overwrite, progress=progress,
                     data={"sprites": asdict(args.sprites), "num_frames": args.num_frames,
                           "seed": args.seed})
    write_json(args.out / "baseline.json", baseline)  # after train: a refused rerun writes none
    return model


if __name__ == "__main__":
    run_tool(main, Args, description=__doc__)
