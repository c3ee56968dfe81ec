"""Config node for :class:`~torchrl_tg.envs.NoisyVelocity` in TorchRL's config system."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING
from torchrl.trainers.algorithms.configs.common import _normalize_hydra_key
from torchrl.trainers.algorithms.configs.transforms import TransformConfig

__all__ = ["NoisyVelocityConfig", "make_noisy_velocity"]


@dataclass
class NoisyVelocityConfig(TransformConfig):
    """Hydra node (``transform: noisy_velocity``) for :class:`~torchrl_tg.envs.NoisyVelocity`.

    Every constructor argument of NoisyVelocity is a field. Put it first in the transform list of
    each *worker's* env (``training_env.create_env_fn.transform``), not above a batched env.

    Examples:
        >>> from hydra.utils import instantiate
        >>> t = instantiate(NoisyVelocityConfig(std=0.05, seed=0))
        >>> type(t).__name__, round(float(t.std), 6)
        ('NoisyVelocity', 0.05)
    """

    std: float = MISSING  # noise standard deviation, >= 0 (the adversary reads it from the env)
    distribution: str = "gaussian"  # gaussian (DR-G) | uniform (DR-U) | kl_ball (DR over TG's KL ball) | none
    velocity_indices: Any = None  # null: the simulator registry's default
    seed: int | None = None  # the transform's own generator; null: OS entropy
    noise_source: Any = None
    kl_radius: float = 0.1  # kl_ball: KL of each episode's kernel, nats per step summed over dims
    num_sigma_points: int = 9  # kl_ball: cells per velocity dim
    observation_key: Any = "observation"
    nominal_observation_key: Any = "nominal_observation"
    noise_key: Any = "transition_noise"
    done_key: Any = "done"
    _target_: str = "torchrl_tg.adapters.torchrl_configs.transforms.make_noisy_velocity"

    def __post_init__(self) -> None:
        super().__post_init__()


def make_noisy_velocity(**kwargs: Any):
    """Builds :class:`~torchrl_tg.envs.NoisyVelocity` from a config (YAML lists become keys)."""
    from torchrl_tg.envs import NoisyVelocity

    for key in ("observation_key", "nominal_observation_key", "noise_key", "done_key"):
        if key in kwargs:
            kwargs[key] = _normalize_hydra_key(kwargs[key])
    if kwargs.get("velocity_indices") is not None:
        kwargs["velocity_indices"] = [int(i) for i in kwargs["velocity_indices"]]
    std = kwargs.pop("std")
    return NoisyVelocity(std, **kwargs)
