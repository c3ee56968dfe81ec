"""Exceptions shared by every layer of the package (defined here so nothing imports upward).

Examples:
    >>> from torchrl_tg.errors import CheckpointError
    >>> issubclass(CheckpointError, RuntimeError)
    True
"""

from __future__ import annotations

__all__ = ["CheckpointError"]


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used for this run; the message says why.

    Raised by :mod:`torchrl_tg.training.checkpoint` (which re-exports it), by the env snapshots of
    :mod:`torchrl_tg.envs.snapshot` and by the collector state of :mod:`torchrl_tg.collectors.state`.
    """
