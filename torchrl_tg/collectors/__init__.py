"""Collectors: :class:`VectorCollector`, a lean in-process collector over gymnasium simulators.

See :mod:`torchrl_tg.collectors.vector` for why it exists and what it reproduces
of the TorchRL pipeline, and :mod:`torchrl_tg.collectors.policy` for the tensor-level actor runner.
"""

from __future__ import annotations

from torchrl_tg.collectors.policy import LeanPolicy
from torchrl_tg.collectors.vector import VectorCollector, torchrl_seed_chain

__all__ = ["LeanPolicy", "VectorCollector", "torchrl_seed_chain"]
