#!/usr/bin/env bash
# The first learning check: TG-PPO vs vanilla PPO vs DR-G PPO on InvertedPendulum-v5
# (100k frames, 3 seeds) and Hopper-v5 (300k frames, 3 seeds), trained under Gaussian velocity
# noise std 0.01 (TG-PPO, DR-G) or none (vanilla), then evaluated under std 0.01 and 0.1.
# Two runs at a time on a 2-core machine. Run from the repository root.
set -euo pipefail
PY=${PY:-.venv/bin/python}
common="collector=vector logger.progress_bar=false eval.episodes=10"
{
for s in 0 1 2; do
  echo "env=inverted_pendulum algo=tg_ppo seed=$s collector.total_frames=100352 eval.interval=20480 hydra.run.dir=runs/learning/ip_tg_ppo_s$s"
  echo "env=inverted_pendulum algo=ppo env.noise.distribution=gaussian seed=$s collector.total_frames=100352 eval.interval=20480 hydra.run.dir=runs/learning/ip_ppo-G_s$s"
  echo "env=inverted_pendulum algo=ppo env.noise.distribution=none seed=$s collector.total_frames=100352 eval.interval=20480 hydra.run.dir=runs/learning/ip_ppo_s$s"
done
for s in 0 1 2; do
  echo "env=hopper algo=tg_ppo seed=$s collector.total_frames=301056 eval.interval=100352 hydra.run.dir=runs/learning/hopper_tg_ppo_s$s"
  echo "env=hopper algo=ppo env.noise.distribution=gaussian seed=$s collector.total_frames=301056 eval.interval=100352 hydra.run.dir=runs/learning/hopper_ppo-G_s$s"
  echo "env=hopper algo=ppo env.noise.distribution=none seed=$s collector.total_frames=301056 eval.interval=100352 hydra.run.dir=runs/learning/hopper_ppo_s$s"
done
} | xargs -P 2 -I{} sh -c "$PY train.py $common {} > /dev/null 2>&1"
# The committed robustness.{csv,json,png} were written by torchrl-tg-robustness, since retired (its
# last version: git show f31757f:torchrl_tg/training/robustness.py), with these two commands:
#   $PY -m torchrl_tg.training.robustness runs/learning/ip_* --std 0.01 0.1 --episodes 10 \
#       --out docs/results/learning_check/inverted_pendulum
#   $PY -m torchrl_tg.training.robustness runs/learning/hopper_* --std 0.01 0.1 --episodes 10 \
#       --out docs/results/learning_check/hopper
# Today's program for the same evaluation (its episodes are seeded per episode, so other numbers):
#   $PY -m torchrl_tg.evaluation.cli runs/learning/hopper_* --noise gaussian --std 0.01 0.1 \
#       --episodes 10 --out <dir>
$PY -m torchrl_tg.evaluation.summarize runs/learning/* --out docs/results/learning_check/training
