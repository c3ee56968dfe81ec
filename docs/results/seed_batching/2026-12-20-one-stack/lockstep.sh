#!/bin/bash
# Before/after lockstep for the one stacked-network implementation (7d262a3 against its parent).
#   git worktree add --detach /tmp/before 7d262a3~1 && git worktree add --detach /tmp/after 7d262a3
# Invocations alternate before/after (A B, then B A), each its own fresh single and S = 8 processes
# taking turns batch by batch (benchmarks/seed_ratio_lockstep.py, the parent's copy for both sides).
# Run once with FPB=1024 PAIRS=1 and once with FPB=2048 PAIRS=2 (2 timed batches per process).
FPB=${FPB:-2048}; PAIRS=${PAIRS:-2}; OUT=${OUT:-.}
cd /tmp/before
run() {  # algo side
  python /tmp/before/benchmarks/seed_ratio_lockstep.py $1 hopper 8 --pairs $PAIRS --reps 2 \
    --frames-per-batch $FPB --root /tmp/$2 --out $OUT/lockstep_${FPB}_$2.jsonl
}
run ppo before; run ppo after; run tg_ppo before; run tg_ppo after
run ppo after; run ppo before; run tg_ppo after; run tg_ppo before
