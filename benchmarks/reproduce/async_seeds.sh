#!/usr/bin/env bash
# When looking takes time (issue: time costs): Dynamic-Obstacles where observing takes k = 2 ticks
# (OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0), on SEED_LIST (0 to 4). A phase's name picks it:
#   bash benchmarks/reproduce/async_seeds.sh bases free_first
#   bash benchmarks/reproduce/async_seeds.sh free_fork held_fork
#   bash benchmarks/reproduce/async_seeds.sh coin periodic coin_first periodic_first
#   bash benchmarks/reproduce/async_seeds.sh target0.5
# bases:      the recipe: each seed's solved synchronous base (gate held) trained on in the
#             asynchronous world for STEPS (1M) at lam = 0, gate held, step size annealed;
# free_first: the same, the gate free from the first asynchronous step (lam = 0: no bonus, no charge);
# free_fork:  the gate freed at lam = 0 on a solved asynchronous base, FORK_STEPS (150k);
# held_fork:  the asynchronous base trained as long, gate held (the always-observing reference);
# coin, periodic: a coin and a periodic gate at each seed's free_fork rate, forked as long;
# coin_first, periodic_first: the same at each seed's free_first rate, trained as long as it;
# target0.5, target0.75: budgets forked from the asynchronous bases (target0.5_300k: for 300k steps);
# scratch:    a base trained from scratch for STEPS, gate held (for the random-ticks preset, whose
#             observation carries the ticks and so differs from the synchronous task's), e.g.
#   OUT=benchmarks/results/dynamic_obstacles_async/random_ticks_1m \
#   ENV_ID=OpCost-MiniGrid-Dynamic-Obstacles-8x8-RandomTicks-v0 bash benchmarks/reproduce/async_seeds.sh scratch
# Two runs at a time (PARALLEL); a finished run is not redone.
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT=${OUT:-benchmarks/results/dynamic_obstacles_async/steps1m}
SYNC_BASES=${SYNC_BASES:-benchmarks/results/dynamic_obstacles_seeds/base_held_predloss}
ENV_ID=${ENV_ID:-OpCost-MiniGrid-Dynamic-Obstacles-8x8-Async-v0}
SEED_LIST=${SEED_LIST:-"0 1 2 3 4"}
STEPS=${STEPS:-1000000}
FORK_STEPS=${FORK_STEPS:-150000}
RATES_FROM=${RATES_FROM:-free_fork}
PARALLEL=${PARALLEL:-2}
job() {
  local phase=$1 seed=$2 run="$OUT/$1/seed$2" from flags
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  case $phase in
    bases)      from="$SYNC_BASES/lam0_seed$seed"; flags="--steps $STEPS --anneal-lr" ;;
    free_first) from="$SYNC_BASES/lam0_seed$seed"; flags="--steps $STEPS --anneal-lr --no-hold-gate" ;;
    scratch)    from=""; flags="--steps $STEPS --anneal-lr" ;;
    free_fork)  from="$OUT/bases/seed$seed"; flags="--steps $FORK_STEPS --anneal-lr --no-hold-gate" ;;
    held_fork)  from="$OUT/bases/seed$seed"; flags="--steps $FORK_STEPS --anneal-lr" ;;
    coin|periodic|coin_first|periodic_first)
      local rate source=$RATES_FROM
      [[ $phase == *_first ]] && source=free_first
      rate=$(.venv/bin/python -c "import json,sys; print(round(json.load(open(sys.argv[1]))['prediction_rate']['mean'], 3))" \
             "$OUT/$source/seed$seed/eval.json") || return 1
      from="$OUT/bases/seed$seed"; flags="--steps $FORK_STEPS --anneal-lr --random-gate $rate"
      [[ $phase == *_first ]] && { from="$SYNC_BASES/lam0_seed$seed"; flags="--steps $STEPS --anneal-lr --random-gate $rate"; }
      [[ $phase == periodic* ]] && flags="$flags --random-gate-periodic" ;;
    target*)    # target0.5, or target0.5_300k: forked for 300k steps instead of FORK_STEPS
      local budget=${phase#target} steps=$FORK_STEPS
      [[ $budget == *_*k ]] && { steps=${budget#*_}; steps=$(( ${steps%k} * 1000 )); budget=${budget%_*}; }
      from="$OUT/bases/seed$seed"; flags="--steps $steps --anneal-lr --target-prediction $budget" ;;
    *) echo "unknown phase $phase" >&2; return 2 ;;
  esac
  [ -n "$from" ] && flags="--from $from $flags"
  OMP_NUM_THREADS=1 .venv/bin/opcost train "$ENV_ID" --seed "$seed" --n-envs 16 $flags \
    --out "$run" > "$run.log" 2>&1 && rm -f "$run.log" && .venv/bin/opcost eval "$run" --episodes 100
}
export -f job
export OUT SYNC_BASES ENV_ID STEPS FORK_STEPS RATES_FROM
mkdir -p "$OUT"
for phase in "$@"; do for seed in $SEED_LIST; do echo "$phase $seed"; done; done |
  xargs -P "$PARALLEL" -L 1 bash -c 'mkdir -p "$OUT/$0"; job $0 $1'
