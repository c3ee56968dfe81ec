#!/usr/bin/env bash
# Training runs of the robustness evaluation (docs/results/evaluation/README.md): PPO (no noise),
# DR-G and DR-U PPO (Gaussian / uniform velocity noise, std 0.01) and TG-PPO (Gaussian std 0.01, the
# package's default adversary, spelt out: KL budget 0.1 nats per step, adversarial collection, the
# adversary's clipped surrogate at 0.2) on InvertedPendulum-v5 (5 seeds, 40,960 frames) and
# Hopper-v5 (3 seeds, 200,704 frames), the seeds of each (env, method) trained as one seed-vectorised
# group (num_seeds). One group at a time, in the order below. Resumable: a complete group is skipped,
# a group with checkpoints resumes (train.py resume=<group dir>). Run from the repository root:
#   nohup nice -n 10 bash docs/results/evaluation/train.sh > logs/evaluation_train.log 2>&1 &
# ENVS and METHODS (space-separated) restrict it, e.g. to run two instances on two cores:
#   ENVS=ip METHODS="ppo ppo-G" bash docs/results/evaluation/train.sh
set -uo pipefail
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs}
export OMP_NUM_THREADS=1

source docs/results/seed_group.sh   # group <dir> <overrides...>

methods=(
  "ppo:algo=ppo env.noise.distribution=none"
  "ppo-G:algo=ppo env.noise.distribution=gaussian env.noise.std=0.01"
  "ppo-U:algo=ppo env.noise.distribution=uniform env.noise.std=0.01"
  "tg_ppo:algo=tg_ppo env.noise.distribution=gaussian env.noise.std=0.01 adversary.kl_target=0.1 adversary.collection=adversarial adversary.clip_epsilon=0.2"
)
ip="env=inverted_pendulum collector.total_frames=40960 eval.interval=8192 eval.episodes=5 checkpoint_interval=8192 seed=0 num_seeds=5"
hopper="env=hopper collector.total_frames=200704 eval.interval=20480 eval.episodes=5 checkpoint_interval=20480 seed=0 num_seeds=3"
ENVS=${ENVS:-ip hopper}
METHODS=${METHODS:-ppo ppo-G ppo-U tg_ppo}
for env in $ENVS; do
  for m in "${methods[@]}"; do
    [[ " $METHODS " == *" ${m%%:*} "* ]] || continue
    group "$RUNS/$env/${m%%:*}" ${!env} ${m#*:}
  done
done
