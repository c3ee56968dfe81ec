"""TG losses inside TorchRL's own trainers (:mod:`torchrl.trainers`).

- :class:`TGValueEstimatorHook`: runs the loss's :class:`~torchrl_tg.objectives.RatioWeightedGAE`
  once per collected batch, on the batch with its time dimension.
- :class:`TwoPlayerOptimizationStepper`: one optimiser, learning rate and gradient clipping per
  player (agent, adversary).
- :func:`make_tg_ppo_trainer`: a :class:`~torchrl.trainers.algorithms.PPOTrainer` wired with both.

See ``docs/compose.md`` for complete programs.
"""

from __future__ import annotations

from torchrl_tg.adapters.torchrl_trainers.hooks import TGValueEstimatorHook
from torchrl_tg.adapters.torchrl_trainers.ppo import make_tg_ppo_trainer
from torchrl_tg.adapters.torchrl_trainers.stepper import TwoPlayerOptimizationStepper

__all__ = ["TGValueEstimatorHook", "TwoPlayerOptimizationStepper", "make_tg_ppo_trainer"]
