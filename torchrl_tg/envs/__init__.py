"""Environments and transforms: :class:`NoisyVelocity` and the simulator adapter registry.

See :mod:`torchrl_tg.envs.simulators` for the built-in simulators and how to add one, and
:mod:`torchrl_tg.envs.batched_step` for the batched step of the MuJoCo locomotion envs.
"""

from __future__ import annotations

from torchrl_tg.envs.batched_step import BatchedMujocoStep
from torchrl_tg.envs.noisy_velocity import NoiseSource, NoisyVelocity, find_noisy_velocity
from torchrl_tg.envs.simulators import (
    CartPoleAdapter,
    MujocoAdapter,
    SimulatorAdapter,
    SimulatorProtocol,
    find_simulator,
    register_simulator,
    registered_simulators,
    unregister_simulator,
    velocity_observation_indices,
)

__all__ = [
    "BatchedMujocoStep",
    "CartPoleAdapter",
    "MujocoAdapter",
    "NoiseSource",
    "NoisyVelocity",
    "SimulatorAdapter",
    "SimulatorProtocol",
    "find_noisy_velocity",
    "find_simulator",
    "register_simulator",
    "registered_simulators",
    "unregister_simulator",
    "velocity_observation_indices",
]
