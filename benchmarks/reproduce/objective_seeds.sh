#!/usr/bin/env bash
# The gate's objective on Dynamic-Obstacles across seeds: forks of each seed's solved lam = 0 run
# (the gate held at observe throughout, the latent-prediction loss on), 50k steps each, evaluated
# on 100 episodes. Two runs at a time; a finished run is not redone; a form's name picks it:
#   bash benchmarks/reproduce/objective_seeds.sh [FORM ...]
# ENV_ID, BASES, OUT, SEED_LIST and STEPS pick another env, e.g. MultiRoom N4-S5 on 3 seeds:
#   ENV_ID=OpCost-MiniGrid-MultiRoom-N4-S5-v0 BASES=benchmarks/results/multiroom_seeds/n4s5_base_450k \
#   OUT=benchmarks/results/multiroom_seeds/n4s5_forks SEED_LIST="0 1 2" STEPS=100000 \
#   bash benchmarks/reproduce/objective_seeds.sh charge_target0.5 charge_target0.7
# EXTRA adds flags to every fork (e.g. the base's recipe: "--no-hold-gate --prediction-coef 0"),
# EPISODES sets the evaluation episodes (100), and BASE_NAME the base runs' names before the seed
# ("lam0_seed"; "seed" forks the coin-trained forks of random_gate_seeds.sh); PARALLEL runs that
# many at a time (2); SEED_OFFSET seeds each fork with its base's seed plus that (0), for a second
# draw of the same forks.
set -uo pipefail
cd "$(dirname "$0")/../.."
BASES=${BASES:-benchmarks/results/dynamic_obstacles_seeds/base_held_predloss}
OUT=${OUT:-benchmarks/results/dynamic_obstacles_seeds/forks_predloss}
ENV_ID=${ENV_ID:-OpCost-MiniGrid-Dynamic-Obstacles-8x8-v0}
SEED_LIST=${SEED_LIST:-"0 1 2 3 4"}
STEPS=${STEPS:-50000}
EXTRA=${EXTRA:-}
EPISODES=${EPISODES:-100}
BASE_NAME=${BASE_NAME:-lam0_seed}
PARALLEL=${PARALLEL:-2}
SEED_OFFSET=${SEED_OFFSET:-0}
declare -A FORMS=(
  [bonus_lam0.005]="--cost-form bonus --lam 0.005"
  [bonus_lam0.01]="--cost-form bonus --lam 0.01"
  [bonus_lam0.015]="--cost-form bonus --lam 0.015"
  [bonus_lam0.02]="--cost-form bonus --lam 0.02"
  [charge_lam0.02]="--cost-form charge --lam 0.02"
  [charge_lam0.05]="--cost-form charge --lam 0.05"
  [charge_lam0.1]="--cost-form charge --lam 0.1"
  [charge_target0.25]="--cost-form charge --target-prediction 0.25 --lam-kp 0.5"
  [charge_target0.5]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5"
  [charge_target0.7]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5"
  [charge_target0.75]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5"
  [charge_target0.85]="--cost-form charge --target-prediction 0.85 --lam-kp 0.5"
  [charge_target0.5_start0.9]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --gate-start-observe 0.9"
  [charge_minsuccess0.95_start0.9]="--cost-form charge --min-success 0.95 --lam-kp 0.5 --gate-start-observe 0.9"
  [charge_minsuccess0.95]="--cost-form charge --min-success 0.95 --lam-kp 0.5"
  [penalty_minsuccess0.95_300k_anneal]="--cost-form penalty --min-success 0.95 --lam-kp 0.5 --steps 300000 --anneal-lr"
  [penalty_minsuccess0.9_300k_anneal]="--cost-form penalty --min-success 0.9 --lam-kp 0.5 --steps 300000 --anneal-lr"
  [charge_target0.5_150k]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000"
  [charge_target0.75_150k]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 150000"
  [charge_target0.5_300k]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000"
  [charge_target0.75_300k]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000"
  [charge_target0.7_300k]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 300000"
  [charge_target0.5_150k_ent0.001]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --ent-coef 0.001"
  [charge_target0.5_300k_lr0.00025]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000 --learning-rate 0.00025"
  [charge_target0.75_300k_ent0.001]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000 --ent-coef 0.001"
  [charge_target0.5_150k_detach]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --detach-critics"
  [charge_target0.5_150k_seq16]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --sequence-length 16"
  [charge_target0.5_150k_since8]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --env-kwargs {\"count_since_observed\":8}"
  [charge_target0.75_300k_since8]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000 --env-kwargs {\"count_since_observed\":8}"
  [charge_target0.5_150k_twosided]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --two-sided"
  [charge_target0.7_300k_ramp200k_twosided]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000 --two-sided"
  [charge_target0.5_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --anneal-lr"
  [charge_target0.75_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --anneal-lr"
  [charge_target0.75_150k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 150000 --anneal-lr"
  [charge_target0.5_150k_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --anneal-lr"
  [charge_target0.5_300k_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000 --anneal-lr"
  [charge_target0.75_300k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000 --anneal-lr"
  [charge_target0.75_450k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 450000 --anneal-lr"
  [charge_target0.75_450k_anneal_gateent0.01]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 450000 --anneal-lr --gate-ent-coef 0.01"
  [charge_target0.75_450k_anneal_gateent0.1]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 450000 --anneal-lr --gate-ent-coef 0.1"
  [charge_target0.75_600k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 600000 --anneal-lr"
  [charge_target0.5_300k_anneal_foresees]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000 --anneal-lr --gate-reads-foreseen-error"
  [charge_target0.75_300k_anneal_foresees]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000 --anneal-lr --gate-reads-foreseen-error"
  [charge_target0.5_150k_ramp100k]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --bonus-ramp 100000"
  [charge_target0.5_300k_ramp200k]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000"
  [charge_target0.7_300k_ramp200k]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000"
  [charge_target0.5_300k_ramp200k_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000 --anneal-lr"
  [charge_target0.7_300k_ramp200k_anneal]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000 --anneal-lr"
  [charge_target0.7_450k_ramp300k]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 450000 --bonus-ramp 300000"
  [charge_target0.75_300k_ramp200k]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 300000 --bonus-ramp 200000"
  [gateonly_target0.5_150k_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 150000 --anneal-lr --train-only-gate"
  [gateonly_target0.75_150k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 150000 --anneal-lr --train-only-gate"
  [gateonly_target0.5_450k_anneal]="--cost-form charge --target-prediction 0.5 --lam-kp 0.5 --steps 450000 --anneal-lr --train-only-gate"
  [gateonly_target0.75_450k_anneal]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 450000 --anneal-lr --train-only-gate"
  [gateonly_target0.7_300k_anneal]="--cost-form charge --target-prediction 0.7 --lam-kp 0.5 --steps 300000 --anneal-lr --train-only-gate"
  [gateonly_target0.75_450k_anneal_since8]="--cost-form charge --target-prediction 0.75 --lam-kp 0.5 --steps 450000 --anneal-lr --train-only-gate --env-kwargs {\"count_since_observed\":8}"
  [foreseen_lookahead_target0.75_150k_anneal]="--gate foreseen --foreseen-target lookahead --target-prediction 0.75 --steps 150000 --anneal-lr"
  [foreseen_target0.5]="--gate foreseen --target-prediction 0.5"
  [foreseen_target0.75]="--gate foreseen --target-prediction 0.75"
  [foreseen_target0.5_150k]="--gate foreseen --target-prediction 0.5 --steps 150000"
  [foreseen_target0.75_150k]="--gate foreseen --target-prediction 0.75 --steps 150000"
)
FORM_NAMES=("$@")
[ ${#FORM_NAMES[@]} -eq 0 ] && FORM_NAMES=("${!FORMS[@]}")
jobs_list() {
  for name in "${FORM_NAMES[@]}"; do
    for seed in $SEED_LIST; do
      echo "$name $seed"
    done
  done
}
run_one() {
  local name=$1 seed=$2 run="$OUT/$1/seed$2"
  [ -f "$run/eval.json" ] && return 0
  rm -rf "$run"
  OMP_NUM_THREADS=1 .venv/bin/opcost train "$ENV_ID" --from "$BASES/$BASE_NAME$seed" --seed "$((seed + SEED_OFFSET))" --steps "$STEPS" \
    --n-envs 16 --no-anneal-lr ${FORMS[$name]} $EXTRA --out "$run" > /dev/null 2> "/tmp/fork_${name}_$seed.err" || { tail -1 "/tmp/fork_${name}_$seed.err"; return 0; }
  .venv/bin/opcost eval "$run" --episodes "$EPISODES"
}
export -f run_one
export OUT BASES BASE_NAME ENV_ID STEPS EXTRA EPISODES SEED_OFFSET
export FORMS_DUMP="$(declare -p FORMS)"
jobs_list | xargs -P "$PARALLEL" -L 1 bash -c 'eval "$FORMS_DUMP"; run_one $0 $1'
