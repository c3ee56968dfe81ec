defaults:
  - collector_schema
  - _self_

# torchrl_tg's VectorCollector: one process stepping gymnasium directly (same keys, values and
# random draws as `single` for a fixed seed, faster: docs/results/throughput.md). CPU policy only; num_workers must be 1.
backend: vector
num_envs: 1
num_workers: 1
frames_per_batch: 2048   # CleanRL: 1 env x 2048 steps
total_frames: 1000000
