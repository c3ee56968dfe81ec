defaults:
  - collector_schema
  - _self_

# VectorCollector over 8 environments x 256 steps per batch (same 2048 frames per batch).
backend: vector
num_envs: 8
num_workers: 1
frames_per_batch: 2048
total_frames: 1000000
