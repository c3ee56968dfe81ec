defaults:
  - collector_schema
  - _self_

# 8 environments x 256 steps per batch in one process (same 2048 frames per batch).
backend: single
num_envs: 8
num_workers: 1
frames_per_batch: 2048
total_frames: 1000000
