# slot (phi(I)) at 2000 demonstrations, seed 0, by the slot row's recipe (../phi-row.sh); the
# feature cache of data/bp8-64x128 gives the first 1000 episodes' phi(I) (the same seeds)
bash results/policies-cpu/bp8/phi-row.sh slot runs/p38/mse-ema-slot-h1-norm-n2000-s0 \
  runs/p38/mse-ema-slot-h1-norm-ibc-ft-n2000-s0 runs/p38/eval-slot-ft-n2000-s0 \
  --data data/bp8-64x128-n2000 --cache data/bp8-64x128/feature_cache --num-episodes 2000
