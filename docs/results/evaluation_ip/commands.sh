#!/usr/bin/env bash
# Small-scale robustness evaluation on InvertedPendulum-v5 (docs/results/evaluation_ip/README.md):
# DR-G PPO and TG-PPO (Gaussian velocity noise std 0.01), 2 seeds each, 40,960 frames, one training
# at a time (2 shared cores), then torchrl-tg-evaluate over the four run folders. Resumable: a
# finished run (summary.json) is skipped, and the evaluation resumes its episodes.csv.
# Run from the repository root.
set -euo pipefail
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs/evaluation_ip}
common="env=inverted_pendulum collector.total_frames=40960 eval.interval=8192 eval.episodes=5 checkpoint_interval=8192 logger.progress_bar=false"
for s in 0 1; do
  for m in "algo=tg_ppo:tg_ppo" "algo=ppo env.noise.distribution=gaussian:ppo-G"; do
    args=${m%%:*}; name=${m##*:}
    dir=$RUNS/${name}_s$s
    [ -f "$dir/summary.json" ] && continue
    OMP_NUM_THREADS=1 $PY train.py $common $args seed=$s hydra.run.dir=$dir > /dev/null 2>&1
  done
done
# What was evaluated on 2026-12-16 (the CPU ran out before ppo-G_s1 finished: it stopped at 16,384
# frames, PREEMPTED, and resumes from its checkpoint when this script is rerun):
OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli $RUNS/tg_ppo_s0 $RUNS/ppo-G_s0 $RUNS/tg_ppo_s1 \
  --out docs/results/evaluation_ip --episodes 5 --noise gaussian --std 0.01 0.1 --mass 0.5 1.5 \
  --friction 1 --attack-kl 0.01 --attack-frames 2000
# The intended grid, once the four runs are complete (resumes the CSV above):
# OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli $RUNS --out docs/results/evaluation_ip \
#   --episodes 50 --noise gaussian uniform --std 0 0.01 0.02 0.05 0.1 --mass 0.5 0.75 1 1.25 1.5 \
#   --friction 0.5 0.75 1 1.25 1.5 --attack-kl 0.003 0.01 0.03
