# A slot-tokens row read with the mask head (bp8-head-s24: tiles 24 apart) by the colour-gate
# MSE token recipe: 64 tokens, positions from the effector, EMA 0.999; then the shrinkage gain
# on its training data and 200 held-out episodes of evaluation seed 0 with the goal track 0.04.
# usage: bash head-token-row.sh RUN ROW OPTIONS...
#   RUN: the training folder (resumed where it has a run.json); ROW: the row's committed folder
#   (the gain is RUN's; where RUN has none, a dry run, ROW's shrinkage-gain.json);
#   OPTIONS: train_policy's data and length options (--data, --num-episodes, --network.glimpse,
#   --train.steps, --train.eval-every)
# Example: bash results/policies-cpu/bp8/head-token-row.sh runs/tok-head results/policies-cpu/bp8/slot-tokens-head-s24-n1000-s0 --data data/bp8-64x128 --num-episodes 1000 --network.glimpse 9 --train.steps 20000 --train.eval-every 10000
set -e
RUN=$1; ROW=$2; shift 2
ARGS="--representation slot-tokens --encoder results/slot-cpu/bp8-head-s24 \
  --token-inference fast-head --tile-stride 24 --tile-merge-colour 0.15 --tile-segments 64 \
  --network.kind mse --network.head-width 256 --network.use-effector --network.use-setpoint \
  --network.history 1 --network.goal-heads 4 --network.free-heads 2 --network.token-width 128 \
  --train.batch-size 64 --train.checkpoint-every 500 --train.seed 0 --eval-episodes 10 \
  --eval-workers 1 --encode-workers 2 --token-frame effector --train.ema 0.999 $*"
if [ -f $RUN/run.json ]; then RESUME=--resume; fi
OMP_NUM_THREADS=1 uv run tools/train_policy.py $ARGS --out $RUN $RESUME
uv run tools/shrinkage_gain.py --policy $RUN --out $RUN/shrinkage-gain.json
GAIN_FILE=$RUN/shrinkage-gain.json
[ -f $GAIN_FILE ] || GAIN_FILE=$ROW/shrinkage-gain.json
GAIN=$(python3 -c "import json, sys; print(round(json.load(open(sys.argv[1]))['gain'], 3))" $GAIN_FILE)
uv run tools/eval_policy.py --policy $RUN --goal-track 0.04 --action-gain $GAIN --num-episodes 200 \
  --seed 0 --workers 2 --threads 1 --videos 2 --out $RUN-eval
