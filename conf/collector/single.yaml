defaults:
  - collector_schema
  - _self_

# TorchRL Collector, one process, 1 env x 2048 steps (num_envs > 1: a SerialEnv in that process).
backend: single
num_envs: 1
num_workers: 1
frames_per_batch: 2048   # CleanRL: 1 env x 2048 steps
total_frames: 1000000
