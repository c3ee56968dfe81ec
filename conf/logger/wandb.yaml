defaults:
  - logger_schema
  - _self_

# TorchRL WandbLogger. offline (default) never asks for a key and needs no network;
# sync later with `wandb sync <run dir>/wandb/offline-run-*`. mode=online needs an account.
backend: wandb
project: torchrl_tg
mode: offline
log_interval: 1
progress_bar: true
