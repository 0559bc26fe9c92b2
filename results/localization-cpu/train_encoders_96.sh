#!/usr/bin/env bash
# Autoencoder and MoCo on the 96x192 data of the CPU Slot Attention recipe (results/slot-cpu),
# for the localization study on the same frames (results/localization-cpu, bp4 and bp8).
# Data: the commands in results/slot-cpu/bp4/README.md and results/slot-cpu/train_bp8.sh.
# Every run resumes where it stopped.
set -euo pipefail
RUNS=${RUNS:-runs/localization-cpu}
# At 48x96 like the 64x128 study's (at 96x192 an autoencoder step of batch 16 took 1.8 s).
COMMON=(--image-size 48 96 --channels 32 --train.batch-size 16 --train.eval-every 500
        --train.checkpoint-every 250 --train.image-every 2000 --train.eval-frames 64)
for n in ${BLOCKS:-4 8}; do
  uv run tools/train_repr.py ae --data "data/bp$n-96x192" --out "$RUNS/ae-bp$n-96x192" --resume \
      "${COMMON[@]}" --decoder-channels 16 --decoder-grid 6 12 --decoder-stride 2 \
      --train.steps "${AE_STEPS:-2000}"
  uv run tools/train_repr.py moco --data "data/bp$n-96x192" --out "$RUNS/moco-bp$n-96x192" \
      --resume "${COMMON[@]}" --train.steps "${MOCO_STEPS:-2000}"
done
