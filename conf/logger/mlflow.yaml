defaults:
  - logger_schema
  - _self_

# TorchRL MLFlowLogger: a run of experiment `project` in $MLFLOW_TRACKING_URI if set, else in the
# file store <run dir>/mlruns (`mlflow ui --backend-store-uri <run dir>/mlruns`). Needs the `mlflow`
# extra (pip install -e ".[mlflow]").
backend: mlflow
project: torchrl_tg
mode: offline
log_interval: 1
progress_bar: true
group: null         # wandb's; unused by MLflow
job_type: train
