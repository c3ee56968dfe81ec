"""Environments and transforms: :class:`NoisyVelocity` and the simulator adapter registry.

See :mod:`torchrl_tg.envs.simulators` for the built-in simulators and how to add one.
"""

from __future__ import annotations

from torchrl_tg.envs.noisy_velocity import NoiseSource, NoisyVelocity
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
    "CartPoleAdapter",
    "MujocoAdapter",
    "NoiseSource",
    "NoisyVelocity",
    "SimulatorAdapter",
    "SimulatorProtocol",
    "find_simulator",
    "register_simulator",
    "registered_simulators",
    "unregister_simulator",
    "velocity_observation_indices",
]
