#!/bin/bash
# Seed-group lockstep ratios (S = 8 over one single-seed run, Hopper, TG-PPO default) before and after
# the per-rollout plans: b0a9ba5 (before) against 84118fb (HEAD of 2026-12-20 20:27, after).
#   git worktree add --detach /tmp/tg24_before b0a9ba5 && git worktree add --detach /tmp/tg24_head 84118fb
# Invocations alternate before/after (B A, then A B), each its own fresh single and S = 8 processes
# taking turns batch by batch (benchmarks/seed_ratio_lockstep.py, HEAD's copy for both sides).
D=/work/main/docs/results/tg_cost/2026-12-20-floor
export OMP_NUM_THREADS=1
run() {  # side
  /tmp/tg24_load.sh "lockstep $1 start"
  /work/main/.venv/bin/python /tmp/tg24_head/benchmarks/seed_ratio_lockstep.py tg_ppo hopper 8 --pairs 2 --reps 3 \
    --frames-per-batch 2048 --root /tmp/tg24_$1 --out $D/lockstep_$1.jsonl
}
run before; run head; run head; run before
/tmp/tg24_load.sh "lockstep done"
