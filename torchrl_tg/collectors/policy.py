"""A tensor-level runner for TensorDict actors: the same maths and random draws, without a TensorDict.

Calling a :class:`~torchrl.modules.ProbabilisticActor` on a one-step TensorDict costs many times
the 64-64 MLP inside it (``docs/results/overheads.md``). The rest is TensorDict bookkeeping
(tensordict 0.14.3): ``TensorDictModule._write_to_tensordict`` calls ``TensorDict.from_any`` on every
output tensor, which runs ``importlib.util.find_spec("h5py")`` each time, plus dispatch, key checks
and ``set`` calls. :class:`LeanPolicy` walks the
actor once, keeps its leaf modules, and runs them on a plain ``dict`` of tensors:

- ``TensorDictModule`` leaves: ``module(*inputs)`` on the tensors named by ``in_keys``;
- :class:`~torchrl_tg.modules.ObservationNormalizer`: its ``normalize`` (what its ``forward`` calls);
- the final ``ProbabilisticTensorDictModule``: the distribution is built exactly as its
  ``get_dist`` builds it (``distribution_class(**{dist_key: tensor}, **distribution_kwargs)``) and,
  for ``ExplorationType.RANDOM`` with ``return_log_prob``, sampled and scored with torchrl's
  ``sample_and_log_prob`` (what ``SafeProbabilisticModule.forward`` calls), otherwise with the
  module's own ``_dist_sample`` and ``dist.log_prob``. Both draw from torch's global generator in
  the same order, so a run with the lean path produces bit-identical actions to one that calls the
  actor on a TensorDict (``tests/test_vector_collector.py`` checks this against TorchRL's
  ``Collector``).

Anything it does not recognise (another module type, a ``safe=True`` projection, several
probabilistic modules) makes :meth:`LeanPolicy.from_actor` return ``None``; the collector then calls
the actor on a TensorDict (slow but general).

``_dist_sample`` is a private method of tensordict 0.14 (pinned in ``pyproject.toml``); the
deterministic-policy test exercises it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict.nn import (
    InteractionType,
    ProbabilisticTensorDictModule,
    TensorDictModule,
    TensorDictSequential,
)
from tensordict.nn.probabilistic import interaction_type
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules.distributions.utils import sample_and_log_prob

__all__ = ["LeanPolicy"]


def _leaves(module: nn.Module) -> list[nn.Module] | None:
    """The leaf modules of nested ``TensorDictSequential``s, in execution order."""
    if isinstance(module, TensorDictSequential) and not isinstance(module, ProbabilisticTensorDictModule):
        if getattr(module, "partial_tolerant", False) or getattr(module, "return_composite", False):
            return None
        out: list[nn.Module] = []
        for sub in module.module:
            leaves = _leaves(sub)
            if leaves is None:
                return None
            out += leaves
        return out
    return [module]


class LeanPolicy:
    """Runs a TensorDict actor's modules on tensors (see the module docstring).

    Call :meth:`from_actor`; calling the result with the observation tensor returns a ``dict``
    ``{out_key: tensor}`` holding every entry the actor would write (for the project's actors:
    ``observation_normalized``, ``loc``/``scale`` or ``logits``, ``action``, ``action_log_prob``).
    The modules are shared with the actor (no copy), so weight updates are seen immediately.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.envs import ExplorationType, set_exploration_type
        >>> from torchrl.modules import ProbabilisticActor
        >>> from torchrl_tg.collectors.policy import LeanPolicy
        >>> net = TensorDictModule(torch.nn.Linear(3, 2), ["observation"], ["logits"])
        >>> actor = ProbabilisticActor(net, in_keys=["logits"], return_log_prob=True,
        ...                            distribution_class=torch.distributions.Categorical)
        >>> lean = LeanPolicy.from_actor(actor)
        >>> obs = torch.randn(4, 3)
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     _ = torch.manual_seed(0)
        ...     out = lean({"observation": obs})
        ...     _ = torch.manual_seed(0)
        ...     td = actor(TensorDict(observation=obs, batch_size=[4]))
        >>> bool((out["action"] == td["action"]).all())
        True
    """

    def __init__(
        self,
        steps: list[Callable[[dict[NestedKey, torch.Tensor]], None]],
        prob: ProbabilisticTensorDictModule,
        in_keys: list[NestedKey],
        out_keys: list[NestedKey],
    ) -> None:
        self._steps = steps
        self._prob = prob
        self._dist_keys = [k[-1] if isinstance(k, tuple) else k for k in prob.dist_keys]
        self._dist_in_keys = list(prob.in_keys)
        self._dist_kwargs = dict(prob.distribution_kwargs)
        self._sample_keys = list(prob.dist_sample_keys)
        self._log_prob_key = prob.log_prob_key if prob.return_log_prob else None
        self.in_keys = in_keys
        self.out_keys = out_keys

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_actor(cls, actor: nn.Module) -> LeanPolicy | None:
        """A lean runner for ``actor``, or ``None`` when its structure is not one this supports."""
        from torchrl_tg.modules import ObservationNormalizer

        leaves = _leaves(actor)
        if not leaves or not isinstance(leaves[-1], ProbabilisticTensorDictModule):
            return None
        prob = leaves[-1]
        if getattr(prob, "safe", False) or prob.num_samples is not None or len(prob.dist_sample_keys) != 1:
            return None
        if any(isinstance(m, ProbabilisticTensorDictModule) for m in leaves[:-1]):
            return None
        steps: list[Callable[[dict], None]] = []
        produced: set = set()
        needed: list = []
        for m in leaves[:-1]:
            if isinstance(m, ObservationNormalizer):
                steps.append(_normalizer_step(m))
            elif type(m) is TensorDictModule and not getattr(m, "out_to_in_map", False):
                steps.append(_module_step(m))
            else:
                return None
            for k in m.in_keys:
                if k not in produced and k not in needed:
                    needed.append(k)
            produced.update(m.out_keys)
        out_keys = [k for m in leaves[:-1] for k in m.out_keys] + list(prob.dist_sample_keys)
        if prob.return_log_prob:
            out_keys.append(prob.log_prob_key)
        return cls(steps, prob, needed, out_keys)

    # ------------------------------------------------------------------ call
    def __call__(
        self,
        values: dict[NestedKey, torch.Tensor],
        interaction: InteractionType | None = None,
    ) -> dict[NestedKey, torch.Tensor]:
        """Fills ``values`` (which holds the inputs, e.g. ``"observation"``) with every output.

        ``interaction`` defaults to what the actor would use: the active
        ``set_exploration_type`` context, else the module's ``default_interaction_type``.
        """
        if interaction is None:
            interaction = interaction_type() or self._prob.default_interaction_type

        for step in self._steps:
            step(values)
        prob = self._prob
        dist = prob.distribution_class(
            **{k: values[src] for k, src in zip(self._dist_keys, self._dist_in_keys)},
            **self._dist_kwargs,
        )
        if self._log_prob_key is not None and interaction is InteractionType.RANDOM:
            # SafeProbabilisticModule.forward's path (the collector's default exploration type)
            sample, log_prob = sample_and_log_prob(dist, torch.Size(), reparameterize=dist.has_rsample)
            values[self._sample_keys[0]] = sample
            values[self._log_prob_key] = log_prob
            return values
        sample = prob._dist_sample(dist, interaction_type=interaction)
        values[self._sample_keys[0]] = sample
        if self._log_prob_key is not None:
            values[self._log_prob_key] = dist.log_prob(sample)
        return values


def _normalizer_step(m: Any) -> Callable[[dict], None]:
    src, dst, normalize = m.in_keys[0], m.out_keys[0], m.normalize

    def step(values: dict) -> None:
        values[dst] = normalize(values[src])

    return step


def _module_step(m: TensorDictModule) -> Callable[[dict], None]:
    in_keys, out_keys, fn = list(m.in_keys), list(m.out_keys), m.module

    if len(out_keys) == 1:
        (dst,) = out_keys

        def step(values: dict) -> None:
            out = fn(*[values[k] for k in in_keys])
            values[dst] = out[0] if isinstance(out, tuple) else out

        return step

    def step_many(values: dict) -> None:
        outs = fn(*[values[k] for k in in_keys])
        for k, v in zip(out_keys, outs):
            values[k] = v

    return step_many
