#!/usr/bin/env bash
# CartPole at the thesis's scale (5.2, Figures 5.2-5.3): PG and AC, with and without the transition
# gradient (the thesis's adversary: fixed beta, nominal collection, +experiment=thesis_cartpole_*),
# 15 seeds per (algorithm, training noise std) trained as one seed group (num_seeds=15), 500k frames
# per seed for PG, 200k for AC (the experiment configs); then each noise level's groups evaluated
# (50 episodes per policy and condition, the thesis's CartPole rule for the policy, Gaussian std grid
# 0 ... 0.02). Training evaluation only at the end (eval.interval = the budget): the thesis's rule
# selects on training returns.
# Resumable: a complete group is skipped, a group with checkpoints resumes, episodes.csv rows done are
# skipped. Run from the repository root:
#   nohup nice -n 5 bash docs/results/cartpole/run.sh > logs/cartpole.log 2>&1 &
# FAMILIES restricts it (e.g. FAMILIES=pg), ONLY_STDS the training noise levels (e.g. ONLY_STDS="0.015 0.02"):
# two processes with disjoint restrictions can share the work.
set -uo pipefail
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs}
export OMP_NUM_THREADS=1

GROUP_LOGS=1
source docs/results/seed_group.sh   # group <dir> <overrides...>

declare -A STDS=([pg]="0.003 0.01" [ac]="0.001 0.01 0.015 0.02")
declare -A FRAMES=([pg]=500000 [ac]=200000)   # as in conf/experiment/thesis_cartpole_<family>.yaml
for family in ${FAMILIES:-pg ac}; do
  for std in ${STDS[$family]}; do
    if [ -n "${ONLY_STDS:-}" ] && [[ " $ONLY_STDS " != *" $std "* ]]; then continue; fi
    mkdir -p "$RUNS/cartpole/${family}_std$std"
    for algo in $family tg_$family; do
      group "$RUNS/cartpole/${family}_std$std/$algo" +experiment=thesis_cartpole_$family algo=$algo \
        env.noise.std=$std seed=0 num_seeds=15 eval.interval=${FRAMES[$family]}
      # keep only the checkpoints the CartPole rule can still select
      [ -d "$RUNS/cartpole/${family}_std$std/$algo" ] && $PY -m torchrl_tg.evaluation.prune "$RUNS/cartpole/${family}_std$std/$algo"
    done
    echo "$(date -u +%FT%TZ) evaluate ${family}_std$std"
    $PY -m torchrl_tg.evaluation.cli "$RUNS/cartpole/${family}_std$std" --out "docs/results/cartpole/${family}_std$std" \
      --episodes 50 --noise gaussian --std 0 0.001 0.005 0.01 0.015 0.02 --selection cartpole_rule
    echo "$(date -u +%FT%TZ) evaluated ${family}_std$std rc=$?"
  done
done
