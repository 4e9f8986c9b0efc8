#!/usr/bin/env bash
# The README's base command, as a new user types it, on seeds never used in tuning (SEED_LIST, 20 to
# 29), each evaluated on 100 episodes; two at a time, a finished run not redone:
#   bash benchmarks/reproduce/readme_base_seeds.sh
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-benchmarks/results/dynamic_obstacles_seeds/readme_base_seeds20_29}
SEED_LIST=${SEED_LIST:-"20 21 22 23 24 25 26 27 28 29"}
job() {
  local run="$OUT/seed$1"
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  OMP_NUM_THREADS=1 .venv/bin/opcost train OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0 --seed "$1" --out "$run" > /dev/null 2>&1 &&
    .venv/bin/opcost eval "$run" --episodes 100
}
export -f job
export OUT
mkdir -p "$OUT"
for seed in $SEED_LIST; do echo "$seed"; done | xargs -P 2 -L 1 bash -c 'job $0'
