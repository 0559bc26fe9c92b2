# Issue 30: the BlockPush4 crop recipe (results/slot-cpu/bp4) trained from the start with
# crop_context, as bp8-context is for BlockPush8, so that it can be read with phi run once on
# the frame. data/bp4-96x192: `uv run tools/collect_demos.py --env BlockPush4-v0
# --num-episodes 400 --image-size 96 192 --workers 2 --seed 0 --segmentation --out
# data/bp4-96x192` (the same settings as the cpu preset's BlockPush4 dataset).
set -euo pipefail
export OMP_NUM_THREADS=1
uv run tools/train_repr.py slot --data data/bp4-96x192 --out runs/p40/slot-bp4-context --resume \
    --image-size 96 192 --num-slots 8 --channels 32 --decoder-channels 32 --decoder-stride 2 \
    --decoder-grid 12 24 --train-crop 32 32 --slot-noise-steps 3000 --implicit --crop-context \
    --inference fast --train.steps 18000 --train.batch-size 16 --train.lr 4e-4 \
    --train.warmup-steps 200 --train.eval-every 1000 --train.checkpoint-every 500 \
    --train.image-every 5000 --train.eval-frames 64
