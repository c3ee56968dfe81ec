defaults:
  - adversary_schema
  - _self_

# The transition adversary p~_theta: a categorical over K sigma-point cells per velocity dimension
# (thesis 4.3), trained by the transition gradient (Theorem 3) with transition adjustment sampling
# (Theorem 4). Selected by adversary=tg, or by the presets algo=tg_ppo|tg_ac|tg_pg.
name: tg
num_sigma_points: 9      # K, odd, >= 3; offsets n * std * sqrt(2 ln 2), n = -(K-1)/2..(K-1)/2
std: null                # null: env.noise.std (a different value is refused)
beta: 1.0                # weight of KL(p~ || p) in the adversary's objective (Objective 2)
ratio_mode: exact        # exact: p~ reweights the nominal density per cell, p~/p is exact;
                         # thesis: nearest sigma point vs Gaussian mass of a small interval (biased)
ratio_clip: null         # per-step truncation of rho (V-trace style); null: none
state_correction: false  # weight the agent's loss by d^{pi,theta}/d^pi (Eq. 3.8-3.10)
state_ratio_clip: 10.0   # truncation of that cumulative product
lr: 3.0e-4
steps_per_round: 1       # adversary optimiser steps per adversary turn (Algorithm 3: one per agent step)
update_every: 1          # the adversary takes its turn on every n-th agent minibatch (1: strict
                         # alternation; larger values trade adversary updates for throughput)
collection: adversarial  # adversarial: the env draws its noise from p~ (no ratio products in the agent's
                         # estimate); nominal: data from p, ratios correct it (the thesis, Theorem 4)
clip_epsilon: 0.2        # PPO's clipped surrogate for the adversary: r = p~/p~_batch clipped to 1 +- eps, so
                         # one batch's 320 steps cannot run it to the saturated optimum; null: unclipped (thesis)
hidden_sizes: [64, 64]
# KL budget (docs/method.md, "The adversary's size"): beta adapted by dual ascent on log beta after
# each adversary turn, so the mean KL(p~ || p) per visited step tracks kl_target. Defaults chosen by
# measurement (docs/results/kl_budget/, Hopper-v5, 2 seeds per budget, adversarial collection with
# clip_epsilon 0.2, 300k frames): second-half mean KL 0.99-1.03x of 0.1 and 0.03 and 1.06-1.15x of
# 0.01 and 0.003, no burst; without the clip every budget burst by 120k-200k frames.
# beta above is then only the initial value.
kl_target: 0.1           # nats per step, summed over velocity dims; null keeps the fixed beta above (the thesis)
kl_per_dim: false        # true: kl_target is per velocity dimension (x D for the summed KL)
kl_lr: 1.0e-3            # dual step on log beta per unit of log(KL / target), clipped to +-log 10
beta_min: 1.0e-3         # bounds of the adapted beta (the initial value is `beta`)
beta_max: 1.0e3
ess_warning: 0.05        # warn when the ESS of the estimator's ratio products falls below this
estimate_refresh: batch  # batch: ratio-weighted estimates once per batch; epoch: recomputed per epoch
alternation: simultaneous  # simultaneous: both players step on each minibatch; strict: the adversary
                         # trains with the agent frozen, estimates are recomputed, then the agent trains
