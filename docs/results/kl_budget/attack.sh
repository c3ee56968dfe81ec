#!/usr/bin/env bash
# The attack of issue 9: one fixed, trained PPO policy (DR-G PPO, Hopper-v5, Gaussian velocity noise
# std 0.01, seed 0; the checkpoint of runs/hopper/ppo-G/s0 at 81,920 frames, deterministic evaluation
# return 1117 in training) attacked by a fresh TransitionAdversary per KL radius, trained against the
# frozen policy for 20,000 frames with adversarial collection (torchrl_tg.evaluation.attack,
# AttackConfig.collection="adversarial", beta adapted by dual ascent toward the radius), then the
# policy evaluated deterministically under the nominal noise and under each attacker.
# Resumable (episodes.csv rows are skipped when rerun). Run from the repository root:
#   cp runs/hopper/ppo-G/s0/checkpoints/last.pt runs/kl_attack/ppo-G_hopper_s0_81920.pt  # when it was at 81,920 frames
#   bash docs/results/kl_budget/attack.sh
set -euo pipefail
PY=${PY:-.venv/bin/python}
OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli runs/kl_attack/ppo-G_hopper_s0_81920.pt \
  --out docs/results/kl_budget/attack --episodes 20 --noise gaussian --std 0.01 \
  --attack-kl 0.003 0.01 0.03 0.1 --attack-frames 20000
