# slot-tokens at 1000 demonstrations read with the mask head (tiles 24 px apart) on the 64x128
# frames of data/bp8-64x128 (area-resized to the model's 96x192): the fifteenth session's
# colour-gate MSE recipe (slot-tokens-ego-glimpse9-gate15-n1000-s0, 71.5% with the goal track)
# with only the reading changed (../head-token-row.sh)
bash results/policies-cpu/bp8/head-token-row.sh runs/p45/tok-head-n1000-s0 "$(dirname "$0")" \
  --data data/bp8-64x128 --num-episodes 1000 --network.glimpse 9 --train.steps 20000 \
  --train.eval-every 10000
