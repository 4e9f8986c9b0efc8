#!/usr/bin/env bash
# The fair random gate on Dynamic-Obstacles: for each seed and each target rate, a fork of the same
# lam = 0 base as the learned gate's (--from), with a coin that predicts at exactly the rate that
# seed's learned gate reached (its eval.json), and the gate head left untrained (held, lam = 0).
# 50k steps, evaluated on 100 episodes; two runs at a time; a finished run is not redone.
#   bash benchmarks/reproduce/random_gate_seeds.sh
set -uo pipefail
cd "$(dirname "$0")/../.."
SEEDS=benchmarks/results/dynamic_obstacles_seeds
ENV_ID=OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0
fork() {
  local target=$1 seed=$2 run="$SEEDS/forks_predloss/random_gate_target$1/seed$2"
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  local rate
  rate=$(.venv/bin/python -c "import json; print(round(json.load(open('$SEEDS/forks_predloss/charge_target$target/seed$seed/eval.json'))['prediction_rate']['mean'], 3))")
  OMP_NUM_THREADS=1 .venv/bin/opcost train "$ENV_ID" --from "$SEEDS/base_held_predloss/lam0_seed$seed" --seed "$seed" \
    --steps 50000 --n-envs 16 --random-gate "$rate" --out "$run" > /dev/null && .venv/bin/opcost eval "$run" --episodes 100
}
export -f fork
export SEEDS ENV_ID
for target in 0.25 0.5 0.75; do for seed in 0 1 2 3 4; do echo "$target $seed"; done; done | xargs -P 2 -L 1 bash -c 'fork $0 $1'
