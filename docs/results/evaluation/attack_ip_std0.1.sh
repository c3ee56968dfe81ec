#!/usr/bin/env bash
# A worst-case adversary comparable with the strong-noise condition: attackers whose KL ball is
# centred on Gaussian noise of std 0.1 (--attack-std), radii 0.1 and 1 nats per step, against seed 0
# of each InvertedPendulum-v5 method, beside the strong noise itself (std 0.1) on the same episode
# seeds. Resumable. Run from the repository root:  bash docs/results/evaluation/attack_ip_std0.1.sh
set -euo pipefail
PY=${PY:-.venv/bin/python}
OMP_NUM_THREADS=1 $PY -m torchrl_tg.evaluation.cli runs/ip/ppo/s0 runs/ip/ppo-G/s0 runs/ip/ppo-U/s0 runs/ip/tg_ppo/s0 \
  --out docs/results/evaluation/ip_attack_std0.1 --episodes 50 --noise gaussian --std 0.1 \
  --attack-kl 0.1 1 --attack-std 0.1 --attack-frames 20000
