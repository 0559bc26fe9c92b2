# rgb+slot at 1000 demonstrations, seed 0, by the slot row's recipe (../phi-row.sh)
bash results/policies-cpu/bp8/phi-row.sh rgb+slot runs/p37/mse-ema-rgb-slot-h1-norm-n1000-s0 \
  runs/p37/mse-ema-rgb-slot-h1-norm-ibc-ft-n1000-s0 runs/p37/eval-rgb-slot-ft-n1000-s0 \
  --data data/bp8-64x128 --num-episodes 1000
