#!/usr/bin/env bash
# Slot Attention encoders with the foreground-weighted loss (--slot.foreground-weight 10):
# the study's slot models, one after another (two jobs side by side thrash the 2 cores).
# Data as in train_encoders.sh. Every run resumes where it stopped.
set -euo pipefail
DATA=${DATA:-/work/data}
RUNS=${RUNS:-runs/fgw}
train() {  # blocks slots steps
  uv run tools/train_repr.py --data "$DATA/bp$1-64x128" --model slot --out "$RUNS/slot-bp$1" \
      --resume --train.steps "$3" --train.batch-size 8 --train.eval-every 250 \
      --train.checkpoint-every 250 --train.image-every 500 --train.eval-frames 128 \
      --slot.channels 32 --slot.decoder-channels 16 --slot.decoder-grid 6 12 \
      --slot.decoder-stride 1 --slot.image-size 48 96 --slot.foreground-weight 10 \
      --slot.encoder-kernel 3 --slot.no-position-keys \
      --slot.num-slots "$2"
}
train 4 8 3000
train 1 6 1500
train 8 11 1000
