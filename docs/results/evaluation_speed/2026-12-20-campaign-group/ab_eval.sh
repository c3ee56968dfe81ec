#!/bin/bash
# interleaved A/B: evaluation_speed.py (raw, group, raw) on the old and the new package, 2 reps each
cd /tmp
for rep in 0 1; do
  for tree in /tmp/ab_old /work/main; do
    echo "== tree $tree rep $rep"
    PYTHONPATH=$tree OMP_NUM_THREADS=1 /work/main/.venv/bin/python /work/main/benchmarks/evaluation_speed.py --runs /work/runs/mujoco/hopper_v4/tg_thesis --env-id Hopper-v4 --episodes 10 --std 0.01 --no-per-policy --reps 1 --raw-steps 10000 2>/dev/null | grep '{'
  done
done
uptime
