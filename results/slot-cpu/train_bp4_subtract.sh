#!/usr/bin/env bash
# Issue 13, BlockPush4: background subtraction + learned decoder head, whole 64x128 frames
# (resized from the 96x192 collection), both cores. Resumes where it stopped.
# Data: uv run tools/collect_demos.py --env BlockPush4-v0 --num-episodes 400 --image-size 96 192 \
#           --workers 2 --seed 0 --segmentation --out data/bp4-96x192
set -euo pipefail
OUT=${OUT:-runs/slot-bp4-subtract}
uv run tools/train_repr.py slot --data data/bp4-96x192 --out "$OUT" --resume \
    --image-size 64 128 --num-slots 9 --channels 32 --decoder-channels 32 --decoder-stride 2 \
    --decoder-grid 8 16 --decoder-learned-upsample --subtract-background \
    --slot-noise-steps 3000 --implicit \
    --train.steps ${STEPS:-8000} --train.batch-size 8 --train.lr 4e-4 --train.warmup-steps 200 \
    --train.eval-every 500 --train.checkpoint-every 250 --train.image-every 2000 \
    --train.eval-frames 64 "$@"
