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
resume: null           # path to a checkpoint.pt (or its run directory) to continue from
stop_after_frames: null
run_name: null         # default: <method>_<env>_s<seed>, e.g. tg_ppo_hopper_s0
num_seeds: 1           # S > 1: train seeds seed..seed+S-1 in one process (one folder per seed,
                       # <out>/s<seed>/; budgets stay per seed; torchrl_tg.training.seeds)

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${tg_method:${algo.name},${adversary.name}}_${env.name}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${tg_method:${algo.name},${adversary.name}}_${env.name}_s${seed}
