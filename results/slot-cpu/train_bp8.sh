#!/usr/bin/env bash
# BlockPush8 encoder of the CPU recipe (results/slot-cpu/bp8): the BlockPush4 recipe unchanged
# (learned K=8 a crop + BO-QSA noise + implicit last iteration, 32x32 crops of 96x192 frames).
# Data: uv run tools/collect_demos.py --env BlockPush8-v0 --num-episodes 400 --image-size 96 192 \
#           --workers 2 --seed 0 --segmentation --out data/bp8-96x192
set -euo pipefail
uv run tools/train_repr.py slot --data data/bp8-96x192 --out runs/slot-bp8-crop32 --resume \
    --image-size 96 192 --num-slots 8 --channels 32 --decoder-channels 32 --decoder-stride 2 \
    --decoder-grid 12 24 --train-crop 32 32 --slot-noise-steps 3000 --implicit \
    --train.steps 18000 --train.batch-size 16 --train.lr 4e-4 --train.warmup-steps 200 \
    --train.eval-every 1000 --train.checkpoint-every 500 --train.image-every 5000 \
    --train.eval-frames 64
