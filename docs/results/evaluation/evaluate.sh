#!/usr/bin/env bash
# Evaluation of the runs of train.sh (docs/results/evaluation/README.md): 50 deterministic episodes per
# policy and condition (the thesis's number; EPISODES overrides), weak (0.01) and strong (0.1) Gaussian
# velocity noise, a learned worst-case adversary at the training budget (0.1 nats per step, 20k
# frames), and a 3 x 3 mass x friction grid. Resumable (episodes.csv rows are skipped when rerun).
set -euo pipefail
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1
# ENVS restricts it (e.g. ENVS=ip while Hopper still trains)
for env in ${ENVS:-ip hopper}; do
  $PY -m torchrl_tg.evaluation.cli runs/$env --out docs/results/evaluation/$env --episodes ${EPISODES:-50} \
    --noise gaussian --std 0.01 0.1 --attack-kl 0.1 --attack-frames 20000 \
    --mass 0.5 1 1.5 --friction 0.5 1 1.5
done
