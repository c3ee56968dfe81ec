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

Inside :meth:`LeanPolicy.frozen` (what :class:`~torchrl_tg.collectors.VectorCollector` enters for
one rollout, which changes no weight, scale or statistic) the project's Gaussian actor
(``make_actor_critic``: an ``ObservationNormalizer``, an MLP of ``nn.Linear`` and stateless
activations, ``AddStateIndependentNormalScale``, ``IndependentNormal`` sampled with
``return_log_prob``) runs as one precomputed plan (:class:`_GaussianPlan`): the normaliser's
statistics, the layers' weights, the scale and ``Normal.log_prob``'s scale-only terms are taken
once per rollout, and each step runs the same torch operations on the same tensors in the same
order (``F.linear``, the activation, ``Normal.rsample``'s ``empty().normal_()``, ``log_prob``'s
arithmetic, ``Independent``'s sum), without the modules' ``__call__``, the two distribution objects
and their argument broadcasting per step. Same bits and the same generator draws
(``tests/test_vector_collector.py``).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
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
        #: the leaf modules before the probabilistic one (set by :meth:`from_actor`)
        self._modules: list[nn.Module] = []
        #: the per-rollout plan while :meth:`frozen` is active (``None`` otherwise)
        self._plan: _GaussianPlan | None = None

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
        lean = cls(steps, prob, needed, out_keys)
        lean._modules = list(leaves[:-1])
        return lean

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        """Within it, calls with ``ExplorationType.RANDOM`` run a plan built once from the current
        weights, scale and normaliser statistics (see the module docstring), when the actor is the
        project's Gaussian one; otherwise, and for other interaction types, the usual path.
        Enter it only around code that changes none of them (one rollout)."""
        self._plan = _GaussianPlan.build(self)
        try:
            yield
        finally:
            self._plan = None

    def mean_action_plan(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        """``obs -> loc``: the project's Gaussian actor's mean action as one plan built now from
        its weights and normaliser statistics (the same bits as the modules' ``loc``), or ``None``
        for another actor. For code that changes neither while it uses the plan (an evaluation)."""
        plan = _GaussianPlan.build(self)
        return None if plan is None else (lambda obs: plan.normalized_and_loc(obs)[1])

    def mean_action_parts(self) -> tuple[torch.Tensor, torch.Tensor, float, Callable, list] | None:
        """:meth:`mean_action_plan` in its parts, for a caller that normalises many
        observations at once: ``(mean, std, clip, loc_of_normalized, layers)``, where
        ``loc_of_normalized(((obs - mean) / std).clamp(-clip, clip))`` is the plan's ``loc`` (no
        clamp for an infinite ``clip``) for float32 ``obs`` on ``mean``'s device, and ``layers`` is
        the MLP it runs (:func:`~torchrl_tg.modules.stacked.layer_plan`); ``None`` for another actor
        or other statistics' dtype than float32 (the plan then casts)."""
        plan = _GaussianPlan.build(self)
        if plan is None or plan._stats_dtype is not torch.float32:
            return None
        return plan._mean, plan._std, plan._clip, plan.loc_of_normalized, plan.layers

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
        if self._plan is not None and interaction is InteractionType.RANDOM:
            return self._plan(values)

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


_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # the constant of torch's Normal.log_prob


class _GaussianPlan:
    """One rollout's policy call for the project's Gaussian actor (see the module docstring).

    Per step: ``(obs - mean) / sqrt(var + eps)`` clipped (``ObservationNormalizer.normalize``), the
    MLP layer by layer, ``loc + eps * scale`` with ``eps = empty(loc.shape).normal_()`` from torch's
    global generator (``Normal.rsample``), and ``-((action - loc) ** 2) / (2 * var) - log(scale) -
    log(sqrt(2 pi))`` summed over the last dim (``Normal.log_prob``, ``Independent``), where
    ``scale``, ``2 * var`` and ``log(scale)`` are computed once per loc shape (the scale is
    state-independent). With torch's argument validation on (its default), a NaN action raises the
    ``ValueError`` the distribution would have raised.
    """

    def __init__(self, normalizer, layers, scale_module, keys) -> None:
        self.normalizer = normalizer
        mean, scale = normalizer._cast_stats(torch.get_default_dtype(), normalizer.mean.device)
        self._stats_dtype = mean.dtype
        self._mean, self._std = mean, scale
        self._clip = float(normalizer.clip)
        self.layers = layers
        self.scale_module = scale_module
        self.norm_key, self.loc_key, self.scale_key, self.sample_key, self.log_prob_key = keys
        self._scale_terms: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self._validate = bool(torch.distributions.Distribution._validate_args)

    @classmethod
    def build(cls, lean: LeanPolicy) -> _GaussianPlan | None:
        """The plan for ``lean``'s actor with its current tensors, or ``None`` if it is not the
        project's Gaussian actor."""
        from tensordict.nn import AddStateIndependentNormalScale
        from torchrl.modules.distributions import IndependentNormal

        from torchrl_tg.modules import ObservationNormalizer
        from torchrl_tg.modules.stacked import flat_layers, layer_plan, no_forward_hooks

        mods, prob = lean._modules, lean._prob
        if (len(mods) != 2 or type(mods[0]) is not ObservationNormalizer or type(mods[1]) is not TensorDictModule
                or prob.distribution_class is not IndependentNormal or lean._dist_kwargs
                or lean._log_prob_key is None or lean._dist_keys != ["loc", "scale"]):
            return None
        norm, head = mods
        if getattr(head, "out_to_in_map", False) or list(head.in_keys) != [norm.out_keys[0]]:
            return None
        if list(head.out_keys) != list(lean._dist_in_keys) or len(head.out_keys) != 2:
            return None
        net = head.module
        seq = list(net) if isinstance(net, nn.Sequential) else [net]
        if not seq or type(seq[-1]) is not AddStateIndependentNormalScale:
            return None
        flat = flat_layers(nn.Sequential(*seq[:-1])) if len(seq) > 1 else None
        if flat is None or not no_forward_hooks([net, *seq, norm]):
            return None
        layers = layer_plan(flat)
        if layers is None:
            return None
        keys = (norm.out_keys[0], *head.out_keys, lean._sample_keys[0], lean._log_prob_key)
        return cls(norm, layers, seq[-1], keys)

    def _terms(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        key = (loc.shape, loc.dtype)
        terms = self._scale_terms.get(key)
        if terms is None:
            scale = self.scale_module.forward(loc)[1]  # state-independent: loc's shape only
            if self._validate and not bool((scale > 0).all()):
                raise ValueError("LeanPolicy: the actor's scale is not positive (a diverged policy?).")
            terms = self._scale_terms[key] = (scale, 2 * scale**2, scale.log())
        return terms

    def normalized_and_loc(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The normalised observation and the Gaussian's ``loc`` (the mean action) of ``obs``."""
        if obs.dtype is not self._stats_dtype or obs.device != self._mean.device:  # normalize's casts
            normalized = h = self.normalizer.normalize(obs)
        else:
            h = (obs - self._mean) / self._std
            if math.isfinite(self._clip):
                h = h.clamp(-self._clip, self._clip)
            normalized = h
        return normalized, self.loc_of_normalized(h)

    def loc_of_normalized(self, h: torch.Tensor) -> torch.Tensor:
        """The MLP's ``loc`` of a normalised observation."""
        for fn, args in self.layers:
            h = fn(h, *args)
        return h

    def __call__(self, values: dict[NestedKey, torch.Tensor]) -> dict[NestedKey, torch.Tensor]:
        values[self.norm_key], loc = self.normalized_and_loc(values["observation"])
        scale, two_var, log_scale = self._terms(loc)
        action = loc + torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_() * scale
        if self._validate and bool(action.isnan().any()):
            raise ValueError("LeanPolicy: the actor's action is NaN (a diverged policy?).")
        values[self.loc_key], values[self.scale_key] = loc, scale
        values[self.sample_key] = action
        values[self.log_prob_key] = (-((action - loc) ** 2) / two_var - log_scale - _LOG_SQRT_2PI).sum(-1)
        return values
