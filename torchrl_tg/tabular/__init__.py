"""Exact tabular robust-MDP oracles and the thesis's FrozenLake validation (section 5.1).

Only numpy and torch are imported here (never torchrl): these are the ground truths the deep-RL
estimators are checked against. Every function accepts numpy arrays or torch tensors and returns
the same kind.

Examples:
    >>> from torchrl_tg.tabular import make_frozenlake, robust_policy_iteration
    >>> lake = make_frozenlake("2x2")
    >>> pi, Q = robust_policy_iteration(lake.P, lake.R, 0.8, radius=0.0, terminal=lake.terminal)
    >>> int(pi[0].argmax())  # down is nominally optimal at state 0 with gamma = 0.8
    1
"""

from __future__ import annotations

from .bounds import max_tv_in_kl_ball, performance_gap_bound, thesis_performance_gap_bound
from .dual import kl_dual_objective, kl_penalized_backup, kl_robust_backup
from .frozenlake import MAPS, TabularMDP, make_frozenlake, time_augment
from .gradient import (
    discounted_occupancy,
    nominal_logits,
    policy_gradient,
    sample_episodes,
    sample_policy_gradient,
    sample_transition_gradient,
    transition_gradient,
    transition_objective,
)
from .policy_iteration import robust_policy_iteration
from .robust_values import (
    penalized_adversary,
    penalized_policy_evaluation,
    policy_evaluation,
    robust_policy_evaluation,
    worst_case_kernel,
)

__all__ = [
    "MAPS",
    "TabularMDP",
    "discounted_occupancy",
    "kl_dual_objective",
    "kl_penalized_backup",
    "kl_robust_backup",
    "make_frozenlake",
    "max_tv_in_kl_ball",
    "nominal_logits",
    "penalized_adversary",
    "penalized_policy_evaluation",
    "performance_gap_bound",
    "policy_evaluation",
    "policy_gradient",
    "robust_policy_evaluation",
    "robust_policy_iteration",
    "sample_episodes",
    "sample_policy_gradient",
    "sample_transition_gradient",
    "thesis_performance_gap_bound",
    "time_augment",
    "transition_gradient",
    "transition_objective",
    "worst_case_kernel",
]
