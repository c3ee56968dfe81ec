#!/bin/bash
# Interleaved A/B of benchmarks/evaluation_speed.py (raw, group, raw in each process) on the old and
# the new package: old = f593ec3 (git worktree add /tmp/ab_old f593ec3), new = fae3cf7 (/tmp/ab_new)
# ; PYTHONPATH picks the package, the benchmark script is the new
# one for both. One process at a time, one torch thread. Rows: the MuJoCo campaign's 15 trained
# hopper_v4/tg_thesis agents (a copy in /tmp/evspeed), 10 episodes each at std 0.01 (as
# ../2026-12-20-campaign-group/); HalfCheetah-v4, 15 untrained agents x 10 episodes (1,000 steps
# each); Walker2d-v4, 15 untrained agents x 50 episodes (they fall within ~100 steps).
# Order per repetition: old first in rep 0, new first in rep 1.
cd /tmp
B=/tmp/ab_new/benchmarks/evaluation_speed.py
PY=/work/main/.venv/bin/python
run() {  # tree, then the benchmark's arguments
  local tree=$1; shift
  echo "== tree $tree $*"
  PYTHONPATH=$tree OMP_NUM_THREADS=1 $PY $B "$@" --reps 1 --no-per-policy --std 0.01 2>/dev/null | grep '{'
}
uptime
for rep in 0 1; do
  if [ $rep = 0 ]; then trees="/tmp/ab_old /tmp/ab_new"; else trees="/tmp/ab_new /tmp/ab_old"; fi
  for tree in $trees; do
    run $tree --runs /tmp/evspeed/tg_thesis --env-id Hopper-v4 --episodes 10 --raw-steps 10000
    run $tree --envs halfcheetah_v4 --seeds 15 --episodes 10 --raw-steps 20000
    run $tree --envs walker2d_v4 --seeds 15 --episodes 50 --raw-steps 10000
  done
  uptime
done
