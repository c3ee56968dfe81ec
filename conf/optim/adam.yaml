defaults:
  - optim_schema
  - _self_

lr: 3.0e-4        # CleanRL; annealed linearly to 0 over collector.total_frames
eps: 1.0e-5       # CleanRL's Adam eps (torch default 1e-8)
anneal_lr: true
max_grad_norm: 0.5
