#!/usr/bin/env bash
# Evaluation of the runs of train.sh (docs/results/evaluation/README.md): 50 deterministic episodes per
# policy and condition (the thesis's number; EPISODES overrides), weak (0.01) and strong (0.1) Gaussian
# velocity noise, a 3 x 3 mass x friction grid, and a learned worst-case adversary at the training
# budget (0.1 nats per step): state-independent, minimising the undiscounted return (gamma 1, lambda
# 1), 50k frames (the attacker of docs/results/kl_budget/attack_v2.sh; condition
# adversary_kl0.1_g1_l1_si). The InvertedPendulum rows of condition adversary_kl0.1 come from the
# first attacker (gamma 0.99, lambda 0.95, state-dependent, 20k frames: --attack-kl 0.1
# --attack-frames 20000 in this script at commit de446c1). Resumable (episodes.csv rows are skipped).
# The shift grid: since 63f026d every method runs it under Gaussian noise of std 0.01 (conditions
# shift_m<m>_f<f>_gaussian_std0.01); the committed rows shift_m<m>_f<f> ran each policy under its own
# training noise (vanilla PPO noise-free), so a rerun adds the new grid beside them.
set -euo pipefail
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1
# ENVS restricts it (e.g. ENVS=ip while Hopper still trains)
for env in ${ENVS:-ip hopper}; do
  $PY -m torchrl_tg.evaluation.cli runs/$env --out docs/results/evaluation/$env --episodes ${EPISODES:-50} \
    --noise gaussian --std 0.01 0.1 --mass 0.5 1 1.5 --friction 0.5 1 1.5 \
    --attack-kl 0.1 --attack-frames 50000 --attack-gamma 1 --attack-lmbda 1 --attack-state-independent
done
