#!/bin/bash
# issue 25, item 1: group vs raw at the campaign's size (15 agents x 50 episodes), wall and CPU ratios
cd /work/main
export OMP_NUM_THREADS=1
B=".venv/bin/python benchmarks/evaluation_speed.py --no-per-policy --reps 2 --raw-steps 20000 --std 0.01"
$B --runs /work/runs/mujoco/walker2d_v4/tg_thesis --env-id Walker2d-v4 --episodes 50 --out /tmp/evs/e50/walker
$B --runs /work/runs/mujoco/hopper_v4/tg_thesis --env-id Hopper-v4 --episodes 50 --out /tmp/evs/e50/hopper
$B --envs halfcheetah_v4 --seeds 15 --episodes 50 --out /tmp/evs/e50/halfcheetah
