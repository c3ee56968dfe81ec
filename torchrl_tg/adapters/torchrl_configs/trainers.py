"""Config nodes for TG-PPO in TorchRL's trainer config system: the trainer and the hook.

:class:`TGPPOTrainerConfig` (``trainer: tg_ppo``) has every field of TorchRL's
:class:`~torchrl.trainers.algorithms.configs.PPOTrainerConfig`, plus ``adversary_optimizer``,
``adversary_clip_norm`` and ``adversary_steps``. Its factory builds the graph so that every
component uses the loss's own modules, then calls :func:`torchrl_tg.adapters.torchrl_trainers.make_tg_ppo_trainer`:

- the collector (a partial, ``_partial_: true``) gets ``policy=loss.actor_network``; a collector
  built with its own policy copy gets the actor's weights before the first batch;
- ``optimizer`` (a partial) is called with ``params=loss.agent_parameters()``,
  ``adversary_optimizer`` (default: the same partial) with ``params=loss.adversary_parameters()``;
- ``clip_norm`` is the agent's max gradient norm, ``adversary_clip_norm`` the adversary's;
- the value estimator is the loss's (configured in ``loss.value_estimator``), run once per
  collected batch by :class:`~torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook`: ``add_gae``/``gae``,
  ``gamma``/``lmbda`` and ``optim_steps_per_batch`` are refused with what to set instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.collectors import BaseCollector
from torchrl.trainers.algorithms.configs.hooks import HookConfig
from torchrl.trainers.algorithms.configs.trainers import PPOTrainerConfig

__all__ = ["TGPPOTrainerConfig", "TGValueEstimatorHookConfig", "make_tg_ppo_trainer_from_config"]


@dataclass
class TGValueEstimatorHookConfig(HookConfig):
    """Hydra node (``hook: tg_value_estimator``) for :class:`~torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook`.

    It has no fields: the hook binds to the trainer's ``loss_module`` when registered. ``trainer:
    tg_ppo`` registers it by itself; list it in ``trainer.hooks`` of TorchRL's own ``trainer: ppo``
    (with ``add_gae: false``) to get the TG estimator there (one optimiser for both players, then).

    Examples:
        >>> from hydra.utils import instantiate
        >>> type(instantiate(TGValueEstimatorHookConfig())).__name__
        'TGValueEstimatorHook'
    """

    _target_: str = "torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook"

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass
class TGPPOTrainerConfig(PPOTrainerConfig):
    """Hydra node (``trainer: tg_ppo``): TorchRL's PPOTrainer wired for TG-PPO (module docstring)."""

    adversary_optimizer: Any = None  # null: a second instance of `optimizer`
    adversary_clip_norm: float | None = None  # null: the adversary's gradient is not clipped
    adversary_steps: int = 1  # adversary optimiser steps per minibatch
    add_gae: bool = False
    gamma: float | None = None  # refused: set loss.value_estimator.gamma
    lmbda: float | None = None  # refused: set loss.value_estimator.lmbda
    progress_bar: bool = False
    _target_: str = "torchrl_tg.adapters.torchrl_configs.trainers.make_tg_ppo_trainer_from_config"


_REFUSED = {
    "add_gae": "the TG loss's estimator runs once per batch in TGValueEstimatorHook; leave add_gae false",
    "gae": "configure the estimator under the loss (- value@loss.value_estimator: ratio_weighted_gae)",
    "gamma": "set loss.value_estimator.gamma",
    "lmbda": "set loss.value_estimator.lmbda",
    "optim_steps_per_batch": "leave it null: each epoch is one pass over the replay buffer",
    "batch_size": "set replay_buffer.batch_size",
    "create_env_fn": "the collector builds the env",
    "async_collection": "TG-PPO needs the collected batch with its time dimension",
}


def _is_set(name: str, value: Any) -> bool:
    return bool(value) if name in ("add_gae", "async_collection") else value is not None


def make_tg_ppo_trainer_from_config(**kwargs: Any):
    """Factory of :class:`TGPPOTrainerConfig` (see the module docstring)."""
    from torchrl_tg.adapters.torchrl_trainers import TGValueEstimatorHook, make_tg_ppo_trainer
    from torchrl_tg.objectives import TGPPOLoss

    for name, fix in _REFUSED.items():
        if _is_set(name, kwargs.pop(name, None)):
            raise ValueError(f"trainer.{name}: not used by trainer=tg_ppo; {fix}.")
    loss = kwargs.pop("loss_module")
    actor_network = kwargs.pop("actor_network", None)
    critic_network = kwargs.pop("critic_network", None)
    if not isinstance(loss, torch.nn.Module):  # a partial
        nets = {k: v for k, v in (("actor_network", actor_network), ("critic_network", critic_network)) if v is not None}
        loss = loss(**nets)
    if not isinstance(loss, TGPPOLoss):
        raise TypeError(f"trainer.loss_module must be a TG loss (loss: tg_ppo), got {type(loss).__name__}.")
    if loss.collection == "adversarial":
        raise ValueError(
            "loss.collection: 'adversarial' needs the env's noise drawn from the loss's adversary, "
            "which the config system cannot wire; use make_tg_ppo_trainer in Python with "
            "NoisyVelocity(noise_source=adversary.noise_source()), or collection: nominal."
        )

    collector = kwargs.pop("collector")
    if not isinstance(collector, BaseCollector):  # a partial: give it the loss's own actor
        collector = collector(policy=loss.actor_network)
    elif collector.policy is not loss.actor_network:
        collector.update_policy_weights_(TensorDict.from_module(loss.actor_network))

    optimizer = kwargs.pop("optimizer")
    adversary_optimizer = kwargs.pop("adversary_optimizer", None)
    if adversary_optimizer is None:
        adversary_optimizer = optimizer
    if isinstance(optimizer, torch.optim.Optimizer) or isinstance(adversary_optimizer, torch.optim.Optimizer):
        raise ValueError(
            "trainer.optimizer / trainer.adversary_optimizer must be partial optimizer configs "
            "(optimizer: adam): they are built on the loss's agent and adversary parameters."
        )
    agent_opt = optimizer(params=loss.agent_parameters())
    adversary_opt = (
        adversary_optimizer(params=loss.adversary_parameters()) if loss.adversary_parameters() else None
    )
    if not kwargs.pop("clip_grad_norm", True) and kwargs.get("clip_norm") is not None:
        raise ValueError("trainer.clip_grad_norm: false (clipping by value) is not supported; clip_norm is a norm.")
    lr_scheduler = kwargs.pop("lr_scheduler", None)
    if lr_scheduler is not None and not isinstance(lr_scheduler, torch.optim.lr_scheduler.LRScheduler):
        lr_scheduler = lr_scheduler(agent_opt)
    hooks = [h for h in (kwargs.pop("hooks", None) or []) if not isinstance(h, TGValueEstimatorHook)]
    if kwargs.get("total_frames") is None:
        kwargs["total_frames"] = collector.total_frames
    for key in ("done_key", "terminated_key", "reward_key", "episode_reward_key", "action_key", "observation_key"):
        if key in kwargs:
            value = kwargs[key]
            kwargs[key] = tuple(value) if not isinstance(value, str) and len(value) > 1 else (
                value if isinstance(value, str) else value[0])
    trainer = make_tg_ppo_trainer(
        collector=collector,
        loss_module=loss,
        agent_optimizer=agent_opt,
        adversary_optimizer=adversary_opt,
        agent_clip_norm=kwargs.pop("clip_norm", None),
        adversary_clip_norm=kwargs.pop("adversary_clip_norm", None),
        adversary_steps=kwargs.pop("adversary_steps", 1),
        lr_scheduler=lr_scheduler,
        **kwargs,
    )
    for index, hook in enumerate(hooks):
        if not hasattr(hook, "register"):
            raise TypeError(f"trainer.hooks[{index}] must be a TorchRL trainer hook, got {type(hook).__name__}.")
        hook.register(trainer)
    return trainer
