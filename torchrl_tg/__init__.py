"""torchrl_tg: robust reinforcement learning by the transition gradient method.

Subpackages (imported on demand so that ``torchrl_tg.tabular`` needs only torch/numpy):

- :mod:`torchrl_tg.envs`: :class:`~torchrl_tg.envs.NoisyVelocity`, transition noise on simulator velocities.
- :mod:`torchrl_tg.modules`: :class:`~torchrl_tg.modules.TransitionAdversary`, the perturbed kernel.
- :mod:`torchrl_tg.objectives`: ratio-weighted GAE and the TG losses.
- :mod:`torchrl_tg.tabular`: exact robust-MDP oracles and the FrozenLake validation.
- :mod:`torchrl_tg.training`: the factories and loop that ``train.py`` composes.
"""

__version__ = "0.1.0"
