# IBC's energy head from the 8-head MSE phase's encoder (bp8/phi-row.sh's fine-tune, seed 1,
# no periodic validation: its last weights, final/, scored), then 200 held-out episodes. It
# ran with --train.init-encoder runs/p40/slot-heads8-s1, the same weights as the folder named.
set -e
export OMP_NUM_THREADS=2
uv run tools/train_policy.py --data data/bp8-64x128 --num-episodes 1000 --representation slot \
  --encoder results/reproduce-cpu/partial/items/slot-k8-blockpush8-96x192-400-1810971aa1/run \
  --network.head-width 256 --network.use-effector --network.history 1 --network.readout-norm \
  --network.spatial-channels 64 64 --network.spatial-strides 1 1 --train.batch-size 32 \
  --train.augment-shift 2 --train.ema 0.999 --train.seed 1 --eval-workers 1 --resume \
  --network.goal-heads 8 --encode-workers 1 --network.kind ibc --train.counter-examples 64 \
  --train.steps 15000 --train.eval-every 0 --train.checkpoint-every 500 \
  --train.init-encoder results/policies-cpu/bp8/mse-ema-slot-h1-norm-heads8-n1000-s1 \
  --out runs/p41/slot-heads8-ft-s1
OMP_NUM_THREADS=1 uv run tools/eval_policy.py --policy runs/p41/slot-heads8-ft-s1 \
  --num-episodes 200 --seed 0 --workers 2 --threads 1 --out runs/p41/slot-heads8-ft-s1-eval
