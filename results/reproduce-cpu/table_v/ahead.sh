# Table V of the cpu preset (calibrated), ahead of the job, each item under the job's own key:
# the items whose training copy_trained.py copied from their early-stopped predecessors first
# (they only score), then the rest (about 10 minutes each on a thread).
# usage: bash results/reproduce-cpu/table_v/ahead.sh
set -e
export OMP_NUM_THREADS=1
for item in "rgb 0.0625" "slot 0.0625" "rgb+slot 0.0625" "slot-tokens 0.0625" "state 0.0625" \
            "rgb 0.125" "slot 0.125" "rgb+slot 0.125" "slot-tokens 0.125" "state 0.125" \
            "state 0.25" "state 0.5" "state 1" "slot 0.25" "rgb 0.25" "rgb+slot 0.25" \
            "slot-tokens 0.25" "rgb 0.5" "slot 0.5" "rgb+slot 0.5" "slot-tokens 0.5" \
            "rgb 1" "slot 1" "rgb+slot 1" "slot-tokens 1"; do
  set -- $item
  echo "== $1 $2 $(date +%T)"
  uv run results/reproduce-cpu/action_item.py $1 $2 | tail -1
done
