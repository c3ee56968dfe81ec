#!/bin/bash
# issue 25, item 1, quiet machine, second run: as run.sh, with the closed-loop raw rate
# (--closed-loop: env.step timed inside the group's first agent's closed loop) beside the hot one.
cd /work/main
export OMP_NUM_THREADS=1
B=".venv/bin/python benchmarks/evaluation_speed.py --no-per-policy --closed-loop --reps 2 --raw-steps 20000 --std 0.01"
D=docs/results/evaluation_speed/2026-12-21-quiet
uptime > $D/load_closed_loop.txt; : > $D/results_closed_loop.jsonl
for e in halfcheetah_v4:HalfCheetah-v4 hopper_v4:Hopper-v4 walker2d_v4:Walker2d-v4; do
  $B --runs /work/runs/mujoco/${e%%:*}/tg_thesis --env-id ${e##*:} --episodes 50 2>/dev/null | grep "^{" >> $D/results_closed_loop.jsonl
  uptime >> $D/load_closed_loop.txt
done
