"""TensorDict modules: the transition adversary and the observation/reward normalisers.

- :class:`TransitionAdversary` / :func:`make_transition_adversary`: the perturbed kernel
  ``p~_theta(xi | s, a)`` over sigma-point cells of the velocity noise, with exact (default) or
  thesis-style transition ratios.
- :class:`SigmaPointKernel`: the per-(s, a) distribution it builds (``log_prob``, ``sample``,
  ``kl_to_nominal``).
- :class:`ObservationNormalizer`, :class:`RewardScaler`, :class:`RunningMeanStd`: running
  statistics updated from whole batches, kept in buffers.
- :mod:`torchrl_tg.modules.sigma_points`: the cell and Gaussian maths.
- :class:`StackedHead`: a head run on parameters stacked over seeds (the seed group's update).
"""

from __future__ import annotations

from torchrl_tg.modules import sigma_points
from torchrl_tg.modules.adversary import (
    SigmaPointKernel,
    TransitionAdversary,
    make_transition_adversary,
)
from torchrl_tg.modules.normalization import ObservationNormalizer, RewardScaler, RunningMeanStd
from torchrl_tg.modules.stacked import StackedHead

__all__ = [
    "ObservationNormalizer",
    "RewardScaler",
    "RunningMeanStd",
    "SigmaPointKernel",
    "StackedHead",
    "TransitionAdversary",
    "make_transition_adversary",
    "sigma_points",
]
