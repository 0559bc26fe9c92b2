# The slot row's MSE phase (bp8/phi-row.sh) on seed 1 with 8 goal heads, no periodic
# validation (its last weights: final/). Ran on one thread beside another training to step
# 16,000 (2026-12-25, runs/p40), then resumed with --resume on two threads to 20,000.
set -e
export OMP_NUM_THREADS=1
uv run tools/train_policy.py --data data/bp8-64x128 --num-episodes 1000 --representation slot \
  --encoder results/reproduce-cpu/partial/items/slot-k8-blockpush8-96x192-400-1810971aa1/run \
  --network.head-width 256 --network.use-effector --network.history 1 --network.readout-norm \
  --network.spatial-channels 64 64 --network.spatial-strides 1 1 --train.batch-size 32 \
  --train.augment-shift 2 --train.ema 0.999 --train.seed 1 --eval-workers 1 --resume \
  --network.goal-heads 8 --network.kind mse --train.steps 20000 --train.checkpoint-every 1000 \
  --train.eval-every 0 --encode-workers 1 --out runs/p40/slot-heads8-s1
