#!/usr/bin/env bash
# The localization study on the 96x192 data of the CPU Slot Attention recipe, with its
# crop-trained encoders read in tiles (results/slot-cpu/bp4, bp8) and an autoencoder and MoCo
# trained on the same frames (../train_encoders_96.sh). Every 12th frame (tiled encoding
# costs ~0.5 s a frame on this CPU). Each block count can run on its own (results merge).
# Usage: bash results/localization-cpu/tiled-96x192/run_study.sh 4 8
#        ONLY="slot slot-matched" bash ... 4   (a subset of the representations)
set -euo pipefail
RUNS=${RUNS:-runs/localization-cpu}
for n in "$@"; do
  ae=$RUNS/ae-bp$n-96x192 moco=$RUNS/moco-bp$n-96x192
  [[ -e $ae/latest.json ]] || ae=-  # not trained (yet): its rows are skipped
  [[ -e $moco/latest.json ]] || moco=-
  uv run tools/eval_localization.py --data "data/bp$n-96x192" --slot "results/slot-cpu/bp$n" \
      --ae "$ae" --moco "$moco" \
      --out results/localization-cpu/tiled-96x192 --frame-stride 12 --probe.steps 2000 \
      --pixel-probe.steps 2000 ${ONLY:+--only $ONLY}
done
