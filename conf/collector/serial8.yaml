defaults:
  - collector_schema
  - _self_

# TorchRL Collector over a SerialEnv of 8 environments x 256 steps (2048 frames per batch).
backend: single
num_envs: 8
num_workers: 1
frames_per_batch: 2048
total_frames: 1000000
