"""torchrl_tg's nodes for TorchRL's Hydra config system (:mod:`torchrl.trainers.algorithms.configs`).

Importing this module registers, next to TorchRL's own nodes in Hydra's ConfigStore:

==============================  ==========================  ==========================================
group / name                    dataclass                   builds
==============================  ==========================  ==========================================
``transform/noisy_velocity``    :class:`NoisyVelocityConfig`        :class:`~torchrl_tg.envs.NoisyVelocity`
``model/transition_adversary``  :class:`TransitionAdversaryConfig`  the adversary, sized from the env
``loss/tg_ppo``                 :class:`TGPPOLossConfig`            :class:`~torchrl_tg.objectives.TGPPOLoss`
``value/ratio_weighted_gae``    :class:`RatioWeightedGAEConfig`     the loss's own RatioWeightedGAE
``hook/tg_value_estimator``     :class:`TGValueEstimatorHookConfig` :class:`~torchrl_tg.adapters.torchrl_trainers.TGValueEstimatorHook`
``trainer/tg_ppo``              :class:`TGPPOTrainerConfig`         a PPOTrainer wired for TG-PPO
==============================  ==========================  ==========================================

A complete YAML, modelled on TorchRL's ``sota-implementations/ppo_trainer/config/config.yaml``, is
``examples/torchrl_config/config.yaml`` (run by ``examples/torchrl_config/train.py``); see
``docs/compose.md``.

Examples:
    >>> from hydra.core.config_store import ConfigStore
    >>> import torchrl_tg.adapters.torchrl_configs  # registers the nodes
    >>> "tg_ppo.yaml" in ConfigStore.instance().repo["trainer"]
    True
"""

from __future__ import annotations

import torchrl.trainers.algorithms.configs  # noqa: F401  (TorchRL's nodes first)
from hydra.core.config_store import ConfigStore

from torchrl_tg.adapters.torchrl_configs.modules import (
    TransitionAdversaryConfig,
    make_transition_adversary_from_env,
)
from torchrl_tg.adapters.torchrl_configs.objectives import (
    RatioWeightedGAEConfig,
    TGPPOLossConfig,
    make_ratio_weighted_gae,
    make_tg_ppo_loss,
)
from torchrl_tg.adapters.torchrl_configs.trainers import (
    TGPPOTrainerConfig,
    TGValueEstimatorHookConfig,
    make_tg_ppo_trainer_from_config,
)
from torchrl_tg.adapters.torchrl_configs.transforms import NoisyVelocityConfig, make_noisy_velocity

__all__ = [
    "NoisyVelocityConfig",
    "RatioWeightedGAEConfig",
    "TGPPOLossConfig",
    "TGPPOTrainerConfig",
    "TGValueEstimatorHookConfig",
    "TransitionAdversaryConfig",
    "make_noisy_velocity",
    "make_ratio_weighted_gae",
    "make_tg_ppo_loss",
    "make_tg_ppo_trainer_from_config",
    "make_transition_adversary_from_env",
    "register_configs",
]

#: (group, name, node) of every node this package adds to TorchRL's config groups.
NODES = (
    ("transform", "noisy_velocity", NoisyVelocityConfig),
    ("model", "transition_adversary", TransitionAdversaryConfig),
    ("loss", "tg_ppo", TGPPOLossConfig),
    ("value", "ratio_weighted_gae", RatioWeightedGAEConfig),
    ("hook", "tg_value_estimator", TGValueEstimatorHookConfig),
    ("trainer", "tg_ppo", TGPPOTrainerConfig),
)


def register_configs() -> None:
    """Stores the nodes in Hydra's ConfigStore (idempotent; done at import)."""
    cs = ConfigStore.instance()
    for group, name, node in NODES:
        cs.store(group=group, name=name, node=node)


register_configs()
