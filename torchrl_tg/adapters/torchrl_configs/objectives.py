"""Config nodes for :class:`~torchrl_tg.objectives.TGPPOLoss` and its :class:`RatioWeightedGAE`.

The estimator must use the loss's *own* critic and adversary. Hydra instantiates every
``${models.value_model}`` interpolation separately, so an estimator node given the critic by
interpolation gets an untrained copy. :class:`RatioWeightedGAEConfig` therefore has no network
fields: it is a partial that the loss node calls with the loss
(``loss.make_value_estimator("ratio_weighted_gae", ...)``), so the estimator holds the same module
objects as the loss.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torchrl.trainers.algorithms.configs.objectives import LossConfig

__all__ = ["RatioWeightedGAEConfig", "TGPPOLossConfig", "make_ratio_weighted_gae", "make_tg_ppo_loss"]


@dataclass
class RatioWeightedGAEConfig(LossConfig):
    """Hydra node (``value: ratio_weighted_gae``) for the TG loss's value estimator.

    Place it under the loss (``- value@loss.value_estimator: ratio_weighted_gae``), not under
    ``trainer.gae``: it is bound to the loss when the loss is built.

    Examples:
        >>> from hydra.utils import instantiate
        >>> from omegaconf import OmegaConf
        >>> make = instantiate(OmegaConf.structured(RatioWeightedGAEConfig(lmbda=0.9)))
        >>> make()  # doctest: +IGNORE_EXCEPTION_DETAIL
        Traceback (most recent call last):
        TypeError: ratio_weighted_gae must be bound to the TG loss ...
    """

    gamma: float = 0.99
    lmbda: float = 0.95
    ratio_clip: float | None = None  # per-step truncation of rho; null: unbiased
    state_correction: bool = False  # write the truncated state-distribution weight
    state_ratio_clip: float | None = 2.0
    average_gae: bool = False
    _target_: str = "torchrl_tg.adapters.torchrl_configs.objectives.make_ratio_weighted_gae"
    _partial_: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()


def make_ratio_weighted_gae(loss_module: Any = None, **hyperparams: Any):
    """Configures ``loss_module``'s RatioWeightedGAE and returns it (``loss.value_estimator``)."""
    if loss_module is None or not hasattr(loss_module, "make_value_estimator"):
        raise TypeError(
            "ratio_weighted_gae must be bound to the TG loss whose critic and adversary it uses: "
            "put it under the loss node (- value@loss.value_estimator: ratio_weighted_gae), "
            "not under trainer.gae (TorchRL would give it copies of the networks)."
        )
    from torchrl_tg.objectives import RATIO_WEIGHTED_GAE

    loss_module.make_value_estimator(RATIO_WEIGHTED_GAE, **hyperparams)
    return loss_module.value_estimator


@dataclass
class TGPPOLossConfig(LossConfig):
    """Hydra node (``loss: tg_ppo``) for :class:`~torchrl_tg.objectives.TGPPOLoss`.

    Every constructor keyword of TGPPOLoss is a field (defaults as in the class), plus
    ``value_estimator`` (a :class:`RatioWeightedGAEConfig`, called with the loss; ``null``: the
    loss's default RatioWeightedGAE, gamma 0.99, lambda 0.95).

    Examples:
        >>> import torch
        >>> from hydra.utils import instantiate
        >>> from tensordict.nn import TensorDictModule as Mod
        >>> from tensordict.nn import ProbabilisticTensorDictModule as Prob
        >>> from tensordict.nn import ProbabilisticTensorDictSequential as Seq
        >>> actor = Seq(Mod(torch.nn.Linear(3, 2), ["observation"], ["logits"]),
        ...             Prob(["logits"], ["action"], distribution_class=torch.distributions.Categorical,
        ...                  return_log_prob=True))
        >>> critic = Mod(torch.nn.Linear(3, 1), ["observation"], ["state_value"])
        >>> loss = instantiate(TGPPOLossConfig(beta=0.1,
        ...     value_estimator=RatioWeightedGAEConfig(lmbda=0.9)), actor_network=actor, critic_network=critic)
        >>> round(float(loss.beta), 6), round(float(loss.value_estimator.lmbda), 6)
        (0.1, 0.9)
        >>> loss.value_estimator.value_network is loss.critic_network
        True
    """

    actor_network: Any = None
    critic_network: Any = None
    adversary_network: Any = None
    clip_epsilon: Any = 0.2  # null: unclipped importance-sampled policy gradient
    entropy_bonus: bool = True
    entropy_coeff: float = 0.0
    critic_coeff: float | None = 0.5
    loss_critic_type: str = "l2"
    normalize_advantage: bool = True
    beta: float = 1.0  # KL weight of the adversary
    collection: str = "nominal"  # nominal (the thesis) | adversarial
    adversary_clip_epsilon: float | None = None  # PPO's clip for the adversary's surrogate; null: unclipped
    value_estimator: Any = None
    _target_: str = "torchrl_tg.adapters.torchrl_configs.objectives.make_tg_ppo_loss"

    def __post_init__(self) -> None:
        super().__post_init__()


def make_tg_ppo_loss(
    actor_network: Any = None,
    critic_network: Any = None,
    adversary_network: Any = None,
    *,
    value_estimator: Any = None,
    **kwargs: Any,
):
    """Builds the TGPPOLoss of a :class:`TGPPOLossConfig`, then binds its value estimator to it."""
    from torchrl_tg.objectives import TGPPOLoss

    if actor_network is None:
        raise ValueError("loss: actor_network is required (e.g. actor_network: ${models.policy_model}).")
    clip = kwargs.get("clip_epsilon")
    if clip is not None and not isinstance(clip, (int, float)):
        kwargs["clip_epsilon"] = tuple(clip)
    loss = TGPPOLoss(actor_network, critic_network, adversary_network, **kwargs)
    if value_estimator is None:
        loss.make_value_estimator()
    elif callable(value_estimator) and not isinstance(value_estimator, type):
        value_estimator(loss)
    else:
        raise TypeError(
            "loss.value_estimator must be a ratio_weighted_gae node (a partial called with the "
            f"loss), got {type(value_estimator).__name__}."
        )
    return loss
