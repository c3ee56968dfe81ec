defaults:
  - logger_schema
  - _self_

# TorchRL TensorboardLogger: one event file per run under <run dir>/logs/<run name>/;
# `tensorboard --logdir <sweep or run dir>` shows every run below it. Needs the `tensorboard` extra
# (pip install -e ".[tensorboard]").
backend: tensorboard
project: torchrl_tg
mode: offline
log_interval: 1
progress_bar: true
group: null         # wandb's; unused by TensorBoard
job_type: train
