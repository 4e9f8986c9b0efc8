#!/usr/bin/env bash
# Continuous control with the two-stream agent (a categorical gate and a Gaussian actor) on
# Pendulum-v1, 3 seeds: stock PPO on the raw env (stock_ppo.py), the lam = 0 base with the same
# settings (the box action layout), then budgets forked from each base with the learned gate, and a
# coin trained as long at the learned gate's rate. One run at a time; a finished run is not redone.
#   bash benchmarks/reproduce/pendulum_seeds.sh
# EXTRA adds flags to the two-stream runs (e.g. "--detach-critics", with OUT elsewhere; the stock PPO
# runs stay in STOCK, $OUT/stock_ppo by default).
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-benchmarks/results/pendulum_seeds}
SEED_LIST=${SEED_LIST:-"0 1 2"}
STEPS=${STEPS:-150000}
FORK_STEPS=${FORK_STEPS:-100000}
TARGETS=${TARGETS:-"0.5 0.75"}
EXTRA=${EXTRA:-}
STOCK=${STOCK:-$OUT/stock_ppo}
SETTINGS="--env-kwargs {\"action_layout\":\"box\"} --n-envs 4 --n-steps 1024 --batch-size 64 --n-epochs 10 --gamma 0.9 --learning-rate 0.001 --ent-coef 0"
export OMP_NUM_THREADS=1
.venv/bin/python benchmarks/reproduce/stock_ppo.py Pendulum-v1 --steps "$STEPS" --seeds $SEED_LIST --out "$STOCK"
run() {  # run FOLDER FLAGS...: trains and evaluates on 20 episodes, unless evaluated already
  local folder=$1; shift
  [ -f "$folder/eval.json" ] && return 0
  rm -rf "$folder"
  .venv/bin/opcost train Pendulum-v1 $SETTINGS --no-anneal-lr $EXTRA --threads 1 "$@" --out "$folder" > /dev/null 2> "/tmp/pendulum_$(basename "$folder").err" \
    && .venv/bin/opcost eval "$folder" --episodes 20 || tail -1 "/tmp/pendulum_$(basename "$folder").err"
}
for seed in $SEED_LIST; do
  run "$OUT/base/lam0_seed$seed" --seed "$seed" --steps "$STEPS"
done
for target in $TARGETS; do
  for seed in $SEED_LIST; do
    base="$OUT/base/lam0_seed$seed"
    run "$OUT/forks/charge_target$target/seed$seed" --from "$base" --seed "$seed" --steps "$FORK_STEPS" \
      --target-prediction "$target" --bonus-metric return --bonus-after -1600
    rate=$(.venv/bin/python -c "import json; print(round(json.load(open('$OUT/forks/charge_target$target/seed$seed/eval.json'))['prediction_rate']['mean'], 3))")
    run "$OUT/forks/random_gate_target$target/seed$seed" --from "$base" --seed "$seed" --steps "$FORK_STEPS" \
      --random-gate "$rate" --bonus-metric return --bonus-after -1600
  done
done
