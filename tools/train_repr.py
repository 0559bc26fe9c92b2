"""Train a representation (Slot Attention, autoencoder or MoCo) on demonstration frames.

    uv run tools/train_repr.py slot --data data/bp4-64x128 --out runs/slot-bp4 \
        --train.steps 3000 --num-slots 7
    uv run tools/train_repr.py ae --help           # each model's own options
    uv run tools/train_repr.py ... --resume        # continue the latest checkpoint exactly
    uv run tools/train_repr.py ... --overwrite     # start over in the same --out
    torchrun --nproc-per-node 2 tools/train_repr.py ...   # DDP (gloo on CPU, NCCL on GPU)

An --out that holds a run already is refused unless --resume (continue the newest intact
checkpoint; nothing there to resume: a new run) or --overwrite (remove that run's checkpoints,
latest.json, metrics and pictures, then start over; other files in --out stay). --resume
refuses another dataset, --heldout, --num-episodes or training setting (only --train.steps,
.device, .checkpoint-every and .image-every may change), and one run at a time holds --out.

The model is a subcommand (slot, ae, moco) followed by its options, so an option of another
model is refused rather than ignored. The last --heldout fraction of the episodes is held out
(DemoDataset.split; every checkpoint's config.json records the split under "data"):
its loss, and for Slot Attention the FG-ARI of its masks against GT segmentation (when the
dataset has it), are logged to OUT/metrics.jsonl; OUT/masks_*.png shows inputs,
reconstructions and masks.
"""

from __future__ import annotations

import tyro

from slots4robots.cli import run_tool
from slots4robots.jobs.train_repr import Args, main

if __name__ == "__main__":
    run_tool(main, Args, description=__doc__, config=(tyro.conf.OmitSubcommandPrefixes,
                                                      tyro.conf.CascadeSubcommandArgs))
