defaults:
  - env_schema
  - _self_

name: ant
id: Ant-v5
noise:
  distribution: gaussian   # gaussian (DR-G, TG) | uniform (DR-U, on [-sqrt(3) std, sqrt(3) std]) | kl_ball (DR over TG's KL ball) | none (vanilla)
  std: 0.01                 # thesis: 0.01 on MuJoCo ("1x"), 0.1 for the "10x" evaluation
  velocity_indices: null   # null: the built-in table in torchrl_tg.envs.simulators
  kl_radius: 0.1           # kl_ball: each episode's random sigma-point kernel is this KL (nats per step, summed over velocity dims) from the Gaussian: TG's adversary.kl_target
  num_sigma_points: 9      # kl_ball: cells per velocity dim (TG's adversary.num_sigma_points)
max_episode_steps: null    # null: the gymnasium default
