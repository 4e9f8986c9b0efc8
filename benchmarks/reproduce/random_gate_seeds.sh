#!/usr/bin/env bash
# The fair random gate on Dynamic-Obstacles: for each seed and each target rate, a fork of the same
# lam = 0 base as the learned gate's (--from), with a coin that predicts at exactly the rate that
# seed's learned gate reached (its eval.json), and the gate head left untrained (held, lam = 0).
# 50k steps, evaluated on 100 episodes; two runs at a time; a finished run is not redone.
#   bash benchmarks/reproduce/random_gate_seeds.sh
# ENV_ID, BASES, FORKS (the learned gate's forks, and where these go), TARGETS, SEED_LIST and STEPS
# pick another env, and EXTRA, EPISODES, BASE_NAME and PARALLEL add flags, set the evaluation
# episodes, the base runs' names before the seed and the runs at a time, as for objective_seeds.sh.
# PERIODIC=1 trains the periodic reference instead (--random-gate-periodic: a fixed beat at that
# rate), into periodic_gate_target<T>. SEED_OFFSET seeds each fork as objective_seeds.sh does.
set -uo pipefail
cd "$(dirname "$0")/../.."
ENV_ID=${ENV_ID:-OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0}
BASES=${BASES:-benchmarks/results/dynamic_obstacles_seeds/base_held_predloss}
FORKS=${FORKS:-benchmarks/results/dynamic_obstacles_seeds/forks_predloss}
TARGETS=${TARGETS:-"0.25 0.5 0.75"}
SEED_LIST=${SEED_LIST:-"0 1 2 3 4"}
STEPS=${STEPS:-50000}
EXTRA=${EXTRA:-}
EPISODES=${EPISODES:-100}
BASE_NAME=${BASE_NAME:-lam0_seed}
PARALLEL=${PARALLEL:-2}
PERIODIC=${PERIODIC:-}
SEED_OFFSET=${SEED_OFFSET:-0}
NAME=random_gate
[ -n "$PERIODIC" ] && NAME=periodic_gate && EXTRA="$EXTRA --random-gate-periodic"
fork() {
  local target=$1 seed=$2 run="$FORKS/${NAME}_target$1/seed$2"
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  local rate
  rate=$(.venv/bin/python -c "import json; print(round(json.load(open('$FORKS/charge_target$target/seed$seed/eval.json'))['prediction_rate']['mean'], 3))")
  OMP_NUM_THREADS=1 .venv/bin/opcost train "$ENV_ID" --from "$BASES/$BASE_NAME$seed" --seed "$((seed + SEED_OFFSET))" \
    --steps "$STEPS" --n-envs 16 --no-anneal-lr --random-gate "$rate" $EXTRA --out "$run" > /dev/null && .venv/bin/opcost eval "$run" --episodes "$EPISODES"
}
export -f fork
export BASES BASE_NAME FORKS ENV_ID STEPS EXTRA EPISODES NAME SEED_OFFSET
for target in $TARGETS; do for seed in $SEED_LIST; do echo "$target $seed"; done; done | xargs -P "$PARALLEL" -L 1 bash -c 'fork $0 $1'
