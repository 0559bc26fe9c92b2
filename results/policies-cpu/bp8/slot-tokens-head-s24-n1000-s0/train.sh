# slot-tokens at 1000 demonstrations read with the mask head (tiles 24 px apart) on the 64x128
# frames of data/bp8-64x128 (area-resized to the model's 96x192): the fifteenth session's
# colour-gate MSE recipe (slot-tokens-ego-glimpse9-gate15-n1000-s0, 71.5% with the goal track)
# with only the reading changed
set -e
RUN=runs/p45/tok-head-n1000-s0
ARGS="--data data/bp8-64x128 --num-episodes 1000 --representation slot-tokens \
  --encoder results/slot-cpu/bp8-head-s24 --token-inference fast-head --tile-stride 24 \
  --tile-merge-colour 0.15 --tile-segments 64 --network.glimpse 9 --network.kind mse \
  --network.head-width 256 --network.use-effector --network.use-setpoint --network.history 1 \
  --network.goal-heads 4 --network.free-heads 2 --network.token-width 128 \
  --train.batch-size 64 --train.steps 20000 --train.eval-every 10000 --train.checkpoint-every 500 \
  --train.seed 0 --eval-episodes 10 --eval-workers 1 --encode-workers 2 --token-frame effector \
  --train.ema 0.999"
if [ -f $RUN/run.json ]; then RESUME=--resume; fi
OMP_NUM_THREADS=1 uv run tools/train_policy.py $ARGS --out $RUN $RESUME
uv run tools/shrinkage_gain.py --policy $RUN --out $RUN/shrinkage-gain.json
# the gain this run measured; where it has none (a dry run), the one committed beside this script
GAIN_FILE=$RUN/shrinkage-gain.json
[ -f $GAIN_FILE ] || GAIN_FILE=$(dirname "$0")/shrinkage-gain.json
GAIN=$(python3 -c "import json, sys; print(round(json.load(open(sys.argv[1]))['gain'], 3))" $GAIN_FILE)
uv run tools/eval_policy.py --policy $RUN --goal-track 0.04 --action-gain $GAIN --num-episodes 200 \
  --seed 0 --workers 2 --threads 1 --videos 2 --out $RUN-eval
