#!/usr/bin/env bash
# The CPU-scale localization study; each block count can run on its own (results merge).
# Usage: bash results/localization-cpu/run_study.sh 1 4 8
#        ONLY="pixels gt-seg" bash ... 8   (a subset of the representations)
set -euo pipefail
DATA=${DATA:-/work/data}
RUNS=${RUNS:-runs/localization-cpu}
for n in "$@"; do
  slot=$RUNS/slot-bp$n
  [[ $n == 4 ]] && slot=results/slot-bp4-cpu  # the 6000-step model of the slot_repr issue
  uv run tools/eval_localization.py --data "$DATA/bp$n-64x128" --slot "$slot" \
      --ae "$RUNS/ae-bp$n" --moco "$RUNS/moco-bp$n" --out results/localization-cpu \
      --frame-stride 6 --probe.steps 2000 --pixel-probe.steps 2000 ${ONLY:+--only $ONLY}
done
