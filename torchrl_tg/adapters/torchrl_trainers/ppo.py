"""``make_tg_ppo_trainer``: TG-PPO inside TorchRL's :class:`~torchrl.trainers.algorithms.PPOTrainer`.

``PPOTrainer`` can take TG-PPO unchanged in its loop (collect -> per-epoch replay-buffer passes ->
one optimiser step per minibatch -> policy weights to the collector); three of its defaults are
wrong for it, and this helper replaces them:

- its GAE (``add_gae=True``) runs once per *epoch* and is plain GAE on a separate estimator: here
  ``add_gae=False`` and a :class:`~torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook` runs the loss's own
  :class:`~torchrl_tg.objectives.RatioWeightedGAE` once per collected batch, on ``[*B, T]``;
- its one ``optimizer`` and one ``clip_norm`` for every parameter: here
  ``optimizer=None`` and a :class:`~torchrl_tg.adapters.torchrl_trainers.TwoPlayerOptimizationStepper` with one
  optimiser, learning rate and clipping per player;
- a replay buffer has to be supplied: here a ``TensorDictReplayBuffer`` over one batch with
  ``SamplerWithoutReplacement`` (every frame once per epoch, as the package's loop does).
"""

from __future__ import annotations

import warnings
from typing import Any

import torch
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.trainers.algorithms import PPOTrainer

from torchrl_tg._kwargs import check_positive_int
from torchrl_tg.adapters.torchrl_trainers.hooks import TGValueEstimatorHook
from torchrl_tg.adapters.torchrl_trainers.stepper import TwoPlayerOptimizationStepper

__all__ = ["make_tg_ppo_trainer"]

# PPOTrainer keywords that this helper owns, with what to use instead
_OWNED = {
    "add_gae": "the TG loss's own estimator runs in TGValueEstimatorHook (configure it with "
    "loss.make_value_estimator(...))",
    "gae": "configure the estimator with loss.make_value_estimator(...)",
    "optimizer": "pass agent_optimizer=... / adversary_optimizer=... (or lr / adversary_lr)",
    "clip_norm": "pass agent_clip_norm=... / adversary_clip_norm=...",
    "clip_grad_norm": "pass agent_clip_norm=... / adversary_clip_norm=...",
    "optim_steps_per_batch": "set minibatch_size=...; every epoch is one pass over the batch",
    "batch_size": "set minibatch_size=...",
}


def make_tg_ppo_trainer(
    *,
    collector: Any,
    loss_module: Any,
    total_frames: int | None = None,
    num_epochs: int = 4,
    minibatch_size: int = 64,
    lr: float = 3e-4,
    adversary_lr: float = 3e-4,
    agent_optimizer: torch.optim.Optimizer | None = None,
    adversary_optimizer: torch.optim.Optimizer | None = None,
    agent_clip_norm: float | None = 0.5,
    adversary_clip_norm: float | None = None,
    adversary_steps: int = 1,
    replay_buffer: Any | None = None,
    progress_bar: bool = False,
    **trainer_kwargs: Any,
) -> PPOTrainer:
    """Builds a TorchRL ``PPOTrainer`` that trains a TG loss (TG-PPO, TG-AC, TG-PG) correctly.

    Keyword Args:
        collector: a TorchRL collector whose policy is ``loss_module.actor_network`` (or a copy:
            the trainer sends the actor's weights to it after every batch) and whose env has a
            :class:`~torchrl_tg.envs.NoisyVelocity` transform.
        loss_module (TGPPOLoss): the loss; its value estimator is configured beforehand with
            ``loss_module.make_value_estimator(gamma=..., lmbda=...)`` (default
            :class:`~torchrl_tg.objectives.RatioWeightedGAE` with gamma 0.99, lambda 0.95).
        total_frames (int, optional): frames to train for. Defaults to ``collector.total_frames``.
        num_epochs (int): passes over each batch. Defaults to ``4``.
        minibatch_size (int): frames per optimisation step. Defaults to ``64``.
        lr (float): the agent's Adam learning rate (ignored if ``agent_optimizer`` is given).
            Defaults to ``3e-4``.
        adversary_lr (float): the adversary's Adam learning rate (ignored if
            ``adversary_optimizer`` is given). Defaults to ``3e-4``.
        agent_optimizer (torch.optim.Optimizer, optional): over ``loss.agent_parameters()``.
        adversary_optimizer (torch.optim.Optimizer, optional): over
            ``loss.adversary_parameters()``.
        agent_clip_norm (float, optional): the agent's max gradient norm. Defaults to ``0.5``
            (the package's ``optim.max_grad_norm``).
        adversary_clip_norm (float, optional): the adversary's max gradient norm. Defaults to
            ``None`` (unclipped, as in the package).
        adversary_steps (int): adversary steps per minibatch. Defaults to ``1``.
        replay_buffer (optional): replaces the default buffer (one batch, sampled without
            replacement in minibatches of ``minibatch_size``).
        progress_bar (bool): TorchRL's tqdm bar. Defaults to ``False``.
        **trainer_kwargs: further :class:`~torchrl.trainers.algorithms.PPOTrainer` keywords
            (``logger``, ``lr_scheduler``, ``seed``, ``log_interval``, ``save_trainer_file``, ...).

    Returns:
        PPOTrainer: call ``.train()``. Its ``optimization_stepper`` holds the two optimisers.

    Raises:
        TypeError: a keyword this helper owns (``add_gae``, ``gae``, ``optimizer``, ``clip_norm``,
            ``optim_steps_per_batch``, ...), with the one to use instead.
        ValueError: a non-positive ``num_epochs``/``minibatch_size``, a collector without
            ``frames_per_batch``, or optimisers that do not hold the loss's own parameters.

    Examples:
        See ``examples/torchrl_ppo_trainer.py`` (a complete program) and ``docs/compose.md``.
    """
    for name in trainer_kwargs:
        if name in _OWNED:
            raise TypeError(f"make_tg_ppo_trainer() does not take {name!r}: {_OWNED[name]}.")
    check_positive_int("num_epochs", num_epochs)
    check_positive_int("minibatch_size", minibatch_size)
    if not hasattr(loss_module, "agent_parameters"):
        raise TypeError(
            "loss_module must be a TG loss (TGPPOLoss, TGACLoss, TGPGLoss), got "
            f"{type(loss_module).__name__}."
        )
    frames_per_batch = getattr(collector, "requested_frames_per_batch", None) or getattr(
        collector, "frames_per_batch", None
    )
    if replay_buffer is None:
        if not frames_per_batch:
            raise ValueError(
                "the collector has no frames_per_batch: pass replay_buffer=... sized to one batch."
            )
        replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(int(frames_per_batch)),
            sampler=SamplerWithoutReplacement(),
            batch_size=minibatch_size,
        )
    if total_frames is None:
        total_frames = collector.total_frames
    if agent_optimizer is None:
        agent_optimizer = torch.optim.Adam(loss_module.agent_parameters(), lr=lr)
    if adversary_optimizer is None and loss_module.adversary_parameters():
        adversary_optimizer = torch.optim.Adam(loss_module.adversary_parameters(), lr=adversary_lr)
    stepper = TwoPlayerOptimizationStepper(
        agent_optimizer,
        adversary_optimizer,
        agent_clip_norm=agent_clip_norm,
        adversary_clip_norm=adversary_clip_norm,
        adversary_steps=adversary_steps,
    )
    stepper.check_loss(loss_module)  # before anything is built around it
    frame_skip = trainer_kwargs.pop("frame_skip", 1)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*experimental/prototype.*", category=UserWarning)
        warnings.filterwarnings("ignore", message=".*hook stage will be replaced.*", category=FutureWarning)
        trainer = PPOTrainer(
            collector=collector,
            total_frames=total_frames,
            frame_skip=frame_skip,
            optim_steps_per_batch=None,  # each epoch runs until the buffer's sampler runs out
            loss_module=loss_module,
            optimizer=None,
            num_epochs=num_epochs,
            replay_buffer=replay_buffer,
            add_gae=False,
            progress_bar=progress_bar,
            **trainer_kwargs,
        )
    TGValueEstimatorHook(loss_module).register(trainer)
    stepper.register(trainer)
    return trainer
