# The training graph: env -> collector -> value estimator + loss -> optimisers -> logger -> loop.
# Swap any node from the command line, e.g.
#   python train.py algo=tg_ppo env=hopper collector=multisync logger=wandb
#   python train.py algo=ppo adversary=tg          # the same as algo=tg_ppo
#   python train.py -m algo=ppo,tg_ppo env=hopper,halfcheetah seed=0,1,2
defaults:
  - train_schema
  - env: hopper
  - adversary: none      # tg: the transition adversary (the presets algo=tg_* select it; listed
                          # before algo so that their override applies)
  - algo: ppo
  - collector: vector
  - optim: adam
  - logger: csv
  - eval: default
  - _self_

seed: 0
device: cpu            # networks and updates; collection always runs on CPU
torch_threads: 1       # 1 thread is fastest for 64-64 MLPs on small CPUs
checkpoint_interval: 100000   # frames between checkpoints (a final one is always written)
keep_checkpoints: false  # true: also keep the policy at each checkpoint in checkpoints/history/
                         # (policy selection by training returns: torchrl-tg-evaluate --selection)
resume: null           # a run (or group) folder, or its checkpoint.pt: continue it in that folder
                       # with its stored config (per-invocation options come from this command)
stop_after_frames: null  # this invocation stops (checkpointed) at this many frames; not stored
extend_budget: false   # true: a continued run may raise collector.total_frames past its budget
                       # (recorded in the checkpoint and summary.json as budget_extensions)
run_name: null         # default: <method>[-kl<target>|-beta<b>]_<env>_<noise><std>_s<seed>,
                       # e.g. tg_ppo-kl0.1_hopper_gaussian0.01_s0 (training.config.default_run_name)
num_seeds: 1           # S > 1: train seeds seed..seed+S-1 in one process (one folder per seed,
                       # <out>/s<seed>/; budgets stay per seed; torchrl_tg.training.seeds)

# A run folder is the run's identity: the same command into the same folder continues its
# checkpoint (or refuses a different config), resume=<dir> runs in <dir>. train.py writes .hydra/
# itself, once, for a new folder (a continuation keeps the first command's record), and removes a
# new folder whose command failed before its first checkpoint.
hydra:
  job:
    chdir: false
  output_subdir: null
  run:
    dir: ${tg_run_dir:${resume},outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${tg_run_name:}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${tg_run_name:}
