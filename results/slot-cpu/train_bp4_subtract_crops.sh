#!/usr/bin/env bash
# Issue 13, BlockPush4: background subtraction on 32x32 crops of 96x192 frames (the sprites'
# object size and cost), sampled slots (5 on a crop, 10 on a whole frame), learned decoder head,
# both cores. Resumes where it stopped.
set -euo pipefail
OUT=${OUT:-runs/slot-bp4-subtract-crops}
uv run tools/train_repr.py slot --data data/bp4-96x192 --out "$OUT" --resume \
    --image-size 96 192 --num-slots 5 --frame-slots 10 --slot-init sampled --implicit \
    --channels 32 --decoder-channels 32 --decoder-stride 2 --decoder-grid 12 24 \
    --decoder-learned-upsample --subtract-background --train-crop 32 32 \
    --train.steps ${STEPS:-30000} --train.batch-size 16 --train.lr 4e-4 --train.warmup-steps 200 \
    --train.eval-every 1000 --train.checkpoint-every 500 --train.image-every 5000 \
    --train.eval-frames 64 "$@"
