#!/usr/bin/env bash
# The attack of issue 9 on one fixed, trained policy: DR-G PPO, Hopper-v5, seed 0, final (200,704
# frames, docs/results/evaluation/train.sh), attacked by a fresh TransitionAdversary per KL radius
# (0.003 ... 0.3 nats per step, adversarial collection, dual ascent on beta, 50,000 frames each),
# then 50 deterministic episodes under it; plus the nominal training noise (std 0.01) and no noise.
# Resumable (episodes.csv rows are skipped when rerun). Run from the repository root:
#   bash docs/results/kl_budget/attack_final.sh
set -euo pipefail
PY=${PY:-.venv/bin/python}
OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli runs/hopper/ppo-G/s0 \
  --out docs/results/kl_budget/attack_final --episodes 50 --noise gaussian --std 0 0.01 \
  --attack-kl 0.003 0.01 0.03 0.1 0.3 --attack-frames 50000
