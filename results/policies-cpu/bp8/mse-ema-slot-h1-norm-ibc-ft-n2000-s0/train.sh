# slot (phi(I)) at 2000 demonstrations, seed 0: the slot row's recipe (the MSE head on phi(I) of
# the K=8 model, two unstrided convs, shift 2; 20,000 steps),
# then IBC's energy head fine-tuning its encoder (15,000), then 200 held-out episodes
set -e
export OMP_NUM_THREADS=1
E=results/reproduce-cpu/partial/items/slot-k8-blockpush8-96x192-400-1810971aa1/run
M=runs/p38/mse-ema-slot-h1-norm-n2000-s0; F=runs/p38/mse-ema-slot-h1-norm-ibc-ft-n2000-s0
COMMON="--data data/bp8-64x128-n2000 --cache data/bp8-64x128/feature_cache \
  --representation slot --encoder $E --num-episodes 2000 \
  --network.head-width 256 --network.use-effector --network.history 1 --network.readout-norm \
  --network.spatial-channels 64 64 --network.spatial-strides 1 1 --train.batch-size 32 \
  --train.augment-shift 2 --train.ema 0.999 --train.seed 0 --eval-workers 1 --resume"
uv run tools/train_policy.py $COMMON --network.kind mse --train.steps 20000 \
  --train.checkpoint-every 250 --train.eval-every 1000 --eval-episodes 20 --out $M
uv run tools/train_policy.py $COMMON --network.kind ibc --train.counter-examples 64 \
  --train.steps 15000 --train.eval-every 5000 --train.checkpoint-every 500 --eval-episodes 10 \
  --train.init-encoder $M --out $F
uv run tools/eval_policy.py --policy $F --num-episodes 200 --seed 0 --workers 1 --threads 1 \
  --out runs/p38/eval-slot-ft-n2000-s0
