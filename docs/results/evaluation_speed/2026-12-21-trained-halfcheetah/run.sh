#!/bin/bash
# issue 25, item 1: HalfCheetah-v4 group vs raw at the campaign's size (15 agents x 50 episodes) with
# the campaign's trained halfcheetah_v4/tg_thesis group (1M frames per seed), then 15 untrained
# agents as in 2026-12-21-campaign-size, one after the other; wall and CPU ratios per rep.
cd /work/main
export OMP_NUM_THREADS=1
B=".venv/bin/python benchmarks/evaluation_speed.py --no-per-policy --reps 2 --raw-steps 20000 --std 0.01"
D=docs/results/evaluation_speed/2026-12-21-trained-halfcheetah
uptime > $D/load.txt
$B --runs /work/runs/mujoco/halfcheetah_v4/tg_thesis --env-id HalfCheetah-v4 --episodes 50 --out /tmp/evs/hc_trained > $D/trained.txt 2>&1
uptime >> $D/load.txt
$B --envs halfcheetah_v4 --seeds 15 --episodes 50 --out /tmp/evs/hc_untrained > $D/untrained.txt 2>&1
uptime >> $D/load.txt
