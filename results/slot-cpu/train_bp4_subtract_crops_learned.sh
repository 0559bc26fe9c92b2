#!/usr/bin/env bash
# Issue 13, BlockPush4: the sprites' best recipe (learned fixed slots + BO-QSA noise over 3000
# steps + implicit, batch 16, lr 4e-4, 32 channels, stride-2 decoder with the learned head) on
# 32x32 crops of background-subtracted 96x192 frames, K=5, both cores. Resumes where it stopped.
set -euo pipefail
OUT=${OUT:-runs/slot-bp4-subtract-crops-learned}
uv run tools/train_repr.py slot --data data/bp4-96x192 --out "$OUT" --resume \
    --image-size 96 192 --num-slots 5 --slot-noise-steps 3000 --implicit \
    --channels 32 --decoder-channels 32 --decoder-stride 2 --decoder-grid 12 24 \
    --decoder-learned-upsample --subtract-background --train-crop 32 32 \
    --train.steps ${STEPS:-30000} --train.batch-size 16 --train.lr 4e-4 --train.warmup-steps 200 \
    --train.eval-every 1000 --train.checkpoint-every 500 --train.image-every 5000 \
    --train.eval-frames 64 "$@"
