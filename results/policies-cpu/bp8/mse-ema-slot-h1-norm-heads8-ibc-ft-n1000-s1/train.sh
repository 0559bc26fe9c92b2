# The slot row's recipe (bp8/phi-row.sh) on seed 1 with 8 goal heads and no periodic
# validations (each phase's last weights, final/, scored), as it ran on 2026-12-25:
# 1. the MSE phase (../mse-ema-slot-h1-norm-heads8-n1000-s1): one thread beside another
#    training to step 16,000 (runs/p40), then resumed (--resume) on two threads to 20,000;
# 2. IBC's energy head from its encoder (this folder; it ran with --train.init-encoder
#    runs/p40/slot-heads8-s1, the same weights as the folder named below), then 200 held-out
#    episodes of evaluation seed 0.
set -e
export OMP_NUM_THREADS=2
COMMON="--data data/bp8-64x128 --num-episodes 1000 --representation slot \
  --encoder results/reproduce-cpu/partial/items/slot-k8-blockpush8-96x192-400-1810971aa1/run \
  --network.head-width 256 --network.use-effector --network.history 1 --network.readout-norm \
  --network.spatial-channels 64 64 --network.spatial-strides 1 1 --train.batch-size 32 \
  --train.augment-shift 2 --train.ema 0.999 --train.seed 1 --eval-workers 1 --resume \
  --network.goal-heads 8 --encode-workers 1 --train.eval-every 0"
uv run tools/train_policy.py $COMMON --network.kind mse --train.steps 20000 \
  --train.checkpoint-every 1000 --out runs/p40/slot-heads8-s1
uv run tools/train_policy.py $COMMON --network.kind ibc --train.counter-examples 64 \
  --train.steps 15000 --train.checkpoint-every 500 \
  --train.init-encoder results/policies-cpu/bp8/mse-ema-slot-h1-norm-heads8-n1000-s1 \
  --out runs/p41/slot-heads8-ft-s1
OMP_NUM_THREADS=1 uv run tools/eval_policy.py --policy runs/p41/slot-heads8-ft-s1 \
  --num-episodes 200 --seed 0 --workers 2 --threads 1 --out runs/p41/slot-heads8-ft-s1-eval
