#!/bin/bash
cd /tmp
B=/work/main/benchmarks/evaluation_speed.py
PY=/work/main/.venv/bin/python
run() { local tree=$1; shift; echo "== tree $tree $*"; PYTHONPATH=$tree OMP_NUM_THREADS=1 $PY $B "$@" --reps 1 --no-per-policy --std 0.01 2>/dev/null | grep '{'; }
uptime
for rep in 0 1; do
  if [ $rep = 0 ]; then trees="/tmp/ab_old /work/main"; else trees="/work/main /tmp/ab_old"; fi
  for tree in $trees; do
    run $tree --envs halfcheetah_v4 --seeds 15 --episodes 10 --raw-steps 20000
  done
  uptime
done
