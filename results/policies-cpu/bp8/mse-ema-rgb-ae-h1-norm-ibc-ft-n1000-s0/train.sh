# rgb+ae (the frame beside the autoencoder's phi(I): the cpu preset's 8-block autoencoder, 2000
# steps at 48x96) at 1000 demonstrations, seed 0, by the slot row's recipe (../phi-row.sh)
ENCODER=results/reproduce-cpu/partial/items/ae-blockpush8-96x192-400-7f394bbe92/run \
  bash results/policies-cpu/bp8/phi-row.sh rgb+ae runs/p38/mse-ema-rgb-ae-h1-norm-n1000-s0 \
  runs/p38/mse-ema-rgb-ae-h1-norm-ibc-ft-n1000-s0 runs/p38/eval-rgb-ae-ft-n1000-s0 \
  --data data/bp8-64x128 --num-episodes 1000
