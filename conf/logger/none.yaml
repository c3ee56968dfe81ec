defaults:
  - logger_schema
  - _self_

backend: none
project: torchrl_tg
mode: disabled
log_interval: 1
progress_bar: false
group: null
job_type: train
