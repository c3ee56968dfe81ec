defaults:
  - collector_schema
  - _self_

# TorchRL MultiSyncCollector: num_workers processes, each stepping num_envs environments.
backend: multisync
num_envs: 4
num_workers: 2
frames_per_batch: 2048
total_frames: 1000000
