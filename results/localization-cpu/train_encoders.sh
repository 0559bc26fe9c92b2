#!/usr/bin/env bash
# Frozen encoders for the CPU-scale localization study (results/localization-cpu).
# Data: uv run tools/collect_demos.py --env BlockPushN-v0 --num-episodes 600 --image-size 64 128 \
#           --workers 2 --seed 0 --segmentation --out /work/data/bpN-64x128   (N = 1, 4, 8)
# The 4-block Slot Attention model is results/slot-bp4-cpu (6000 steps, K=8).
# Every run resumes where it stopped (--resume on an empty folder starts fresh).
set -euo pipefail
DATA=${DATA:-/work/data}
RUNS=${RUNS:-runs/localization-cpu}
SMALL=(--train.batch-size 8 --train.eval-every 500 --train.checkpoint-every 250
       --train.image-every 1000 --train.eval-frames 128)
GEOM=(--channels 32 --decoder-channels 16 --decoder-grid 6 12 --decoder-stride 2
      --image-size 48 96)
train() {  # model blocks steps extra...
  local model=$1 n=$2 steps=$3; shift 3
  uv run tools/train_repr.py "$model" --data "$DATA/bp$n-64x128" \
      --out "$RUNS/$model-bp$n" --resume --train.steps "$steps" "${SMALL[@]}" "$@"
}
SLOT=("${GEOM[@]}")
AE=("${GEOM[@]}")
MOCO=(--channels 32 --image-size 48 96)
train ae 4 1200 "${AE[@]}"
train moco 4 1200 "${MOCO[@]}"
train slot 1 800 "${SLOT[@]}" --num-slots 6
train ae 1 400 "${AE[@]}"
train moco 1 400 "${MOCO[@]}"
train slot 8 600 "${SLOT[@]}" --num-slots 11
train ae 8 300 "${AE[@]}"
train moco 8 300 "${MOCO[@]}"
