# The slot row's recipe (bp8/phi-row.sh) on seed 0 with 8 goal heads, validations included,
# as it ran on 2026-12-24/25 (runs/p42): the MSE phase (../mse-ema-slot-h1-norm-heads8-n1000-s0)
# on two threads to step 8750, resumed there on one thread beside other work; IBC's energy
# head from its encoder (this folder) on one thread; then 200 held-out episodes of evaluation
# seed 0 (the evaluation on 2 workers: results depend neither on workers nor on an interruption).
set -e
bash results/policies-cpu/bp8/phi-row.sh slot runs/p42/slot-heads8-s0 runs/p42/slot-heads8-ft-s0 \
  runs/p42/slot-heads8-ft-s0-eval --data data/bp8-64x128 --num-episodes 1000 --network.goal-heads 8
