defaults:
  - adversary_schema
  - _self_

# No adversary: the agent trains on the nominal kernel (PPO, AC, PG and the DR baselines).
name: none
# Nothing builds an adversary from the fields below when name is none; they are set because the
# schema has no defaults (every field comes from a YAML). They are the thesis's settings (a fixed
# beta, nominal collection, no adversary clip); conf/adversary/tg.yaml explains each field.
num_sigma_points: 9
std: null
beta: 1.0
ratio_mode: exact
ratio_clip: null
state_correction: false
state_ratio_clip: 10.0
lr: 3.0e-4
steps_per_round: 1
update_every: 1
collection: nominal
clip_epsilon: null
hidden_sizes: [64, 64]
kl_target: null
kl_per_dim: false
kl_lr: 1.0e-3
beta_min: 1.0e-3
beta_max: 1.0e3
ess_warning: 0.05
estimate_refresh: batch
alternation: simultaneous
