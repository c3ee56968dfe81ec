#!/bin/bash
# issue 25, item 1, on a quiet machine (the campaign finished, nothing else running): group vs raw
# single-env env.step at the campaign's size (15 trained agents x 50 episodes, std 0.01, start-up
# included), the campaign's trained tg_thesis group of each env, one env after the other.
#   run.sh                -> results.jsonl, load.txt (first run)
#   run.sh --closed-loop  -> results_closed_loop.jsonl, load_closed_loop.txt (second run: also the
#                            env.step rate inside the group's first agent's closed loop)
cd /work/main
export OMP_NUM_THREADS=1
B=".venv/bin/python benchmarks/evaluation_speed.py --no-per-policy --reps 2 --raw-steps 20000 --std 0.01 $*"
D=docs/results/evaluation_speed/2026-12-21-quiet
S=${1:+_closed_loop}
uptime > $D/load$S.txt; : > $D/results$S.jsonl
for e in halfcheetah_v4:HalfCheetah-v4 hopper_v4:Hopper-v4 walker2d_v4:Walker2d-v4; do
  $B --runs /work/runs/mujoco/${e%%:*}/tg_thesis --env-id ${e##*:} --episodes 50 2>/dev/null | grep "^{" >> $D/results$S.jsonl
  uptime >> $D/load$S.txt
done
