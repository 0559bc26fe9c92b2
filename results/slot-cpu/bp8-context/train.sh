# Issue 30: the BlockPush8 crop recipe (results/slot-cpu/train_bp8.sh) trained from the start
# with crop_context (phi of each training crop widened by phi's receptive radius: exactly the
# whole frame's phi there), so that the model can be read with phi run once on the frame.
set -euo pipefail
export OMP_NUM_THREADS=1
uv run tools/train_repr.py slot --data data/bp8-96x192 --out runs/p38/slot-bp8-context --resume \
    --image-size 96 192 --num-slots 8 --channels 32 --decoder-channels 32 --decoder-stride 2 \
    --decoder-grid 12 24 --train-crop 32 32 --slot-noise-steps 3000 --implicit --crop-context \
    --inference fast --train.steps 18000 --train.batch-size 16 --train.lr 4e-4 \
    --train.warmup-steps 200 --train.eval-every 1000 --train.checkpoint-every 500 \
    --train.image-every 5000 --train.eval-frames 64
