defaults:
  - logger_schema
  - _self_

# TorchRL CSVLogger: one CSV per metric under <run dir>/logs/<run name>/scalars/{train,eval,time,adversary}/
backend: csv
project: torchrl_tg
mode: offline
log_interval: 1      # batches between log writes
progress_bar: true
group: null         # wandb's (wandb.yaml); unused by CSV
job_type: train
