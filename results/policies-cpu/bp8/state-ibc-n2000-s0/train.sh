# The GT-state IBC policy of results/ibc-cpu/state-bp8 (90.5% at 1000 demonstrations) trained
# on 2000: the ceiling of issue 30's slot-tokens >= 90% at 2000 (the same 2000 seeds as the
# token rows; the state policy reads no frame, so the 96x192 copy serves)
set -e
RUN=runs/p45/state-ibc-n2000-s0
if [ -f $RUN/run.json ]; then RESUME=--resume; fi
OMP_NUM_THREADS=1 uv run tools/train_policy.py --data data/bp8-96x192-n2000 --representation state \
  --num-episodes 2000 --network.head-width 256 --network.state-width 512 \
  --network.state-layers 3 --network.goal-object --train.batch-size 64 \
  --train.counter-examples 64 --train.steps 20000 --train.eval-every 5000 --eval-episodes 20 \
  --eval-workers 1 --out $RUN $RESUME
uv run tools/eval_policy.py --policy $RUN --env BlockPush8-v0 --num-episodes 200 --seed 0 \
  --workers 1 --threads 1 --videos 2 --out $RUN-eval
