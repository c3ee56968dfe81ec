#!/usr/bin/env bash
# The attack of issue 9, second attacker: the same fixed policy as attack_final.sh (DR-G PPO,
# Hopper-v5, seed 0, final at 200,704 frames) and the same budgets, attacked by a state-independent
# TransitionAdversary (one kernel for every state: only its 6 x 9 cell logits trained) that minimises
# the undiscounted return (attacker gamma 1, lambda 1: Monte-Carlo returns, the critic as baseline),
# 50,000 frames per radius, then 50 deterministic episodes under it; plus the nominal noise and none.
# Why: the first attacker (gamma 0.99, state-dependent) raised this policy's return at every radius
# up to 0.03 (README). Resumable. Run from the repository root (runs/hopper/ppo-G/s0 from
# experiments/state/evaluation/hopper, see experiments/state/README.md):
#   bash docs/results/kl_budget/attack_v2.sh
set -euo pipefail
PY=${PY:-.venv/bin/python}
OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli runs/hopper/ppo-G/s0 \
  --out docs/results/kl_budget/attack_v2 --episodes 50 --noise gaussian --std 0 0.01 \
  --attack-kl ${RADII:-0.003 0.01 0.03 0.1 0.3} --attack-frames 50000 \
  --attack-gamma 1 --attack-lmbda 1 --attack-state-independent
