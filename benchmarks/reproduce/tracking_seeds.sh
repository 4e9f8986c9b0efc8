#!/usr/bin/env bash
# The learned gate on the task whose optimum is computed (OpCost-Tracking-v0 with a = 0.9, the price
# of a measurement 2, 50 steps): SEED_LIST (0 to 2), each trained for 300k steps at lam = price
# (the charge) with Pendulum's recipe for a Gaussian actor, and evaluated on 100 episodes taking
# each head's likeliest action; then tabulated beside the optimum by tracking_table.py.
#   bash benchmarks/reproduce/tracking_seeds.sh && python benchmarks/reproduce/tracking_table.py
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-benchmarks/results/tracking/a0.9_price2}
SEED_LIST=${SEED_LIST:-"0 1 2"}
for seed in $SEED_LIST; do
  run="$OUT/seed$seed"
  [ -f "$run/eval.json" ] && continue
  rm -rf "$run"
  OMP_NUM_THREADS=1 .venv/bin/opcost train OpCost-Tracking-v0 --env-kwargs '{"a": 0.9}' --lam 2 --cost-form charge \
    --steps 300000 --seed "$seed" --n-envs 4 --n-steps 1024 --batch-size 64 --n-epochs 10 --gamma 0.9 \
    --learning-rate 0.001 --ent-coef 0 --out "$run" > /dev/null 2>&1 &&
    .venv/bin/opcost eval "$run" --episodes 100 --deterministic
done
