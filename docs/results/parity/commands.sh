#!/usr/bin/env bash
# Baseline parity: vanilla PPO (no transition noise) on Hopper-v5, 1M frames, 3 seeds,
# CleanRL ppo_continuous_action hyperparameters (the defaults), evaluated every 100k frames with
# 10 deterministic episodes; the final evaluation (10 episodes) is the reported return.
set -euo pipefail
PY=${PY:-.venv/bin/python}
for s in 0 1 2; do
  $PY train.py env=hopper algo=ppo env.noise.distribution=none collector=vector seed=$s \
      collector.total_frames=1000000 eval.interval=100000 eval.episodes=10 \
      logger.progress_bar=false hydra.run.dir=runs/parity/ppo_hopper_s$s
done
$PY -m torchrl_tg.evaluation.summarize runs/parity/ppo_hopper_s* --out docs/results/parity
