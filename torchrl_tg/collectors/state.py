"""Collector state for checkpoints: what a collector needs to continue collection exactly.

Two kinds of collectors are supported, dispatched on what they offer:

- torchrl_tg's own (:class:`~torchrl_tg.collectors.VectorCollector`) snapshot themselves through
  ``collector_state()`` / ``load_collector_state(state)``;
- TorchRL's ``Collector`` keeps the carried step tensordict in ``Collector._carrier`` (a private
  attribute of torchrl 0.14); it is saved with :func:`~torchrl_tg.envs.snapshot.env_snapshot` of
  ``collector.env`` (the simulators, their RNGs and the noise generators).

:func:`collector_checkpoint_state` returns the entries a checkpoint payload stores
(``"collector_state"``, or ``"carrier"`` and ``"env"``); :func:`restore_collector_state` puts them
back. Everything is ``torch.load(weights_only=True)``-loadable.

Examples:
    >>> import gymnasium as gym
    >>> import torch
    >>> from tensordict.nn import TensorDictModule
    >>> from torchrl.modules import ProbabilisticActor
    >>> from torchrl_tg.collectors import VectorCollector
    >>> from torchrl_tg.collectors.state import collector_checkpoint_state, restore_collector_state
    >>> net = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
    >>> actor = ProbabilisticActor(net, in_keys=["logits"],
    ...                            distribution_class=torch.distributions.Categorical)
    >>> col = VectorCollector([lambda: gym.make("CartPole-v1")], actor, frames_per_batch=8,
    ...                       noise_std=0.01, seed=0)
    >>> payload = collector_checkpoint_state(col)
    >>> sorted(payload)
    ['collector_state']
    >>> restore_collector_state(col, payload)
    >>> col.shutdown()
"""

from __future__ import annotations

from typing import Any

from tensordict import TensorDict

from torchrl_tg.envs.snapshot import env_snapshot, restore_env_snapshot
from torchrl_tg.errors import CheckpointError

__all__ = ["collector_checkpoint_state", "restore_collector_state"]


def collector_checkpoint_state(collector: Any) -> dict[str, Any]:
    """The checkpoint entries that let ``collector`` continue exactly (``{}`` if it has none).

    Returns:
        ``{"collector_state": ...}`` for collectors with ``collector_state()``; ``{"carrier": ...,
        "env": ...}`` for TorchRL's ``Collector`` once it has a carried step; else ``{}``.
    """
    if collector is None:
        return {}
    if callable(getattr(collector, "collector_state", None)):
        # torchrl_tg's own collectors (VectorCollector) snapshot themselves
        return {"collector_state": collector.collector_state()}
    if getattr(collector, "_carrier", None) is not None:
        carrier = collector._carrier.cpu()
        return {
            "carrier": {
                "batch_size": list(carrier.batch_size),
                "data": carrier.flatten_keys("/").to_dict(),
            },
            "env": env_snapshot(collector.env),
        }
    return {}


def restore_collector_state(collector: Any, payload: dict[str, Any]) -> None:
    """Puts the carried step tensordict and the simulators back where the checkpoint left them.

    Args:
        collector: the collector of the resumed run.
        payload: a checkpoint payload holding :func:`collector_checkpoint_state`'s entries (other
            entries are ignored; nothing happens without them).

    Raises:
        CheckpointError: the checkpoint was written by the other kind of collector, or for a
            different number of envs.
    """
    if "collector_state" in payload:
        if not callable(getattr(collector, "load_collector_state", None)):
            raise CheckpointError(
                "resume: the checkpoint was written by collector.backend=vector; resume it with the "
                "same backend"
            )
        collector.load_collector_state(payload["collector_state"])
        return
    if "carrier" not in payload:
        return
    if getattr(collector, "_carrier", None) is None:
        raise CheckpointError(
            "resume: the checkpoint was written by a TorchRL collector (collector.backend=single or "
            "multisync); resume it with the same backend"
        )
    carrier = TensorDict(payload["carrier"]["data"], batch_size=payload["carrier"]["batch_size"])
    collector._carrier.update_(carrier.unflatten_keys("/"))
    restore_env_snapshot(collector.env, payload["env"])
