# slot-tokens at 2000 demonstrations read with the mask head (tiles 24 px apart), 96x192 frames
# (../head-token-row.sh)
bash results/policies-cpu/bp8/head-token-row.sh runs/p44/tok-head-n2000-s0 "$(dirname "$0")" \
  --data data/bp8-96x192-n2000 --num-episodes 2000 --network.glimpse 13 --train.steps 30000 \
  --train.eval-every 10000
# This run was stopped at its 20,000-step validation for the session's time (runs/p44/after20k.sh):
# best/ is those weights (validation 3 of 10 at 10,000 and at 20,000); then, as above:
#   uv run tools/shrinkage_gain.py --policy RUN --out RUN/shrinkage-gain.json            # 1.482
#   uv run tools/eval_policy.py --policy RUN --goal-track 0.04 --action-gain 1.482 --num-episodes 200 \
#     --seed 0 --workers 2 --threads 1 --videos 2 --out RUN-eval
# the data: uv run tools/collect_demos.py --env BlockPush8-v0 --num-episodes 2000 --image-size 96 192 \
#   --workers 2 --seed 0 --out data/bp8-96x192-n2000      # 913 s; 33 failed of 2033 attempts
