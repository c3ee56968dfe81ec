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
# wandb group: by default the sweep's folder in a multirun (every job of one sweep shares it) and
# the run folder with num_seeds > 1 (every seed shares it); none for a single run. Any name wins;
# logger.group=null: no group. (torchrl_tg.training.config.default_wandb_group)
group: ${tg_wandb_group:}
job_type: train
