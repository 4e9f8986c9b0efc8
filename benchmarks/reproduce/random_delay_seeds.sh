#!/usr/bin/env bash
# Random time costs on Dynamic-Obstacles, 3 seeds: observing takes k = 2 ticks (asynchronous), or
# 1 to 3 ticks drawn uniformly on every step (mean 2, observe_ticks=[1, 3]); predicting takes 1.
# Per setting: a lam = 0 base per seed (the gate held at observe), then a fork of each with a
# prediction budget of 0.5 (charge form), 50k steps; the asynchronous bases are not all solved by
# 150k, so a base with an evaluation success of 0.5 is forked (--bonus-after 0.5). Finished runs
# are not redone.
#   bash benchmarks/reproduce/random_delay_seeds.sh
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=benchmarks/results/dynamic_obstacles_random_delay
ENV_ID=OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0
declare -A SETTINGS=([fixed_k2]="--asynchronous" [uniform_1_3]="--env-kwargs {\"observe_ticks\":[1,3]}")
for name in fixed_k2 uniform_1_3; do
  OMP_NUM_THREADS=1 .venv/bin/opcost sweep "$ENV_ID" --lam 0 --seeds 3 --steps 150000 --n-envs 16 --bonus-after 0.9 \
    --episodes 100 ${SETTINGS[$name]} --out "$OUT/$name/base"
done
fork() {
  local name=$1 seed=$2 run="$OUT/$1/target0.5/seed$2"
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  OMP_NUM_THREADS=1 .venv/bin/opcost train "$ENV_ID" --from "$OUT/$name/base/lam0_seed$seed" --seed "$seed" \
    --steps 50000 --n-envs 16 --no-anneal-lr ${SETTINGS[$name]} --bonus-after 0.5 --cost-form charge --target-prediction 0.5 --lam-kp 0.5 \
    --out "$run" > /dev/null && .venv/bin/opcost eval "$run" --episodes 100
}
export -f fork
export OUT ENV_ID
export SETTINGS_DUMP="$(declare -p SETTINGS)"
for name in fixed_k2 uniform_1_3; do for seed in 0 1 2; do echo "$name $seed"; done; done |
  xargs -P 2 -L 1 bash -c 'eval "$SETTINGS_DUMP"; fork $0 $1'
