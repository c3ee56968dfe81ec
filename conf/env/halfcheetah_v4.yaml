defaults:
  - env_schema
  - _self_

name: halfcheetah_v4
id: HalfCheetah-v4    # the thesis's task (gymnasium 1.x makes it with a DeprecationWarning)
noise:
  distribution: gaussian   # gaussian (DR-G, TG) | uniform (DR-U, on [-sqrt(3) std, sqrt(3) std]) | none (vanilla)
  std: 0.01                 # thesis: 0.01 on MuJoCo ("1x"), 0.1 for the "10x" evaluation
  velocity_indices: null   # null: the built-in table in torchrl_tg.envs.simulators
max_episode_steps: null    # null: the gymnasium default
