"""Transition-gradient objectives: ratio-weighted GAE, its value estimator, and the TG losses.

- :func:`ratio_weighted_gae` (+ :func:`ratio_weighted_gae_loop`, its loop reference): GAE under the
  perturbed kernel by transition adjustment sampling.
- :class:`RatioWeightedGAE`: the TorchRL value estimator built on it.
- :class:`TGPPOLoss` (Algorithm 3), :class:`TGACLoss` (Algorithm 2), :class:`TGPGLoss` (Algorithm 1).
"""

from __future__ import annotations

from torchrl_tg.objectives.functional import (
    RatioWeightedGAEOutput,
    effective_sample_size,
    ratio_weighted_gae,
    ratio_weighted_gae_loop,
    ratio_weighted_gae_terms,
    ratio_weighted_return,
    transition_gradient_surrogate,
)
from torchrl_tg.objectives.tg_loss import TGACLoss, TGPGLoss, TGPPOLoss
from torchrl_tg.objectives.value import RATIO_WEIGHTED_GAE, RatioWeightedGAE

__all__ = [
    "RATIO_WEIGHTED_GAE",
    "RatioWeightedGAE",
    "RatioWeightedGAEOutput",
    "TGACLoss",
    "TGPGLoss",
    "TGPPOLoss",
    "effective_sample_size",
    "ratio_weighted_gae",
    "ratio_weighted_gae_loop",
    "ratio_weighted_gae_terms",
    "ratio_weighted_return",
    "transition_gradient_surrogate",
]
