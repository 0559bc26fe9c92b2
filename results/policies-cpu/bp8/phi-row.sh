# A frozen-encoder row by the slot row's recipe: the MSE head on the encoder's features
# (phi(I) at 24x48; with rgb+, the frame resized beside them), two unstrided 64-channel convs,
# shift 2, 20,000 steps; then IBC's energy head fine-tuning its encoder (15,000); then 200
# held-out episodes of evaluation seed 0.
# usage: bash phi-row.sh REPRESENTATION MSE_RUN FINE_TUNE_RUN EVAL_OUT OPTIONS...
#   OPTIONS: train_policy's data options (--data, --num-episodes, --cache); ENCODER=RUN
#   reads another encoder's features (default: the 8-block Slot Attention model)
# Example: bash results/policies-cpu/bp8/phi-row.sh slot runs/slot-mse runs/slot-ft runs/slot-eval --data data/bp8-64x128 --num-episodes 1000
set -e
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # one thread unless told
REP=$1; M=$2; F=$3; EVAL=$4; shift 4
E=${ENCODER:-results/reproduce-cpu/partial/items/slot-k8-blockpush8-96x192-400-1810971aa1/run}
COMMON="--representation $REP --encoder $E \
  --network.head-width 256 --network.use-effector --network.history 1 --network.readout-norm \
  --network.spatial-channels 64 64 --network.spatial-strides 1 1 --train.batch-size 32 \
  --train.augment-shift 2 --train.ema 0.999 --train.seed 0 --eval-workers 1 --resume $*"
uv run tools/train_policy.py $COMMON --network.kind mse --train.steps 20000 \
  --train.checkpoint-every 250 --train.eval-every 1000 --eval-episodes 20 --out $M
uv run tools/train_policy.py $COMMON --network.kind ibc --train.counter-examples 64 \
  --train.steps 15000 --train.eval-every 5000 --train.checkpoint-every 500 --eval-episodes 10 \
  --train.init-encoder $M --out $F
uv run tools/eval_policy.py --policy $F --num-episodes 200 --seed 0 --workers 1 --threads 1 \
  --out $EVAL
