"""Networks of S seeds evaluated as one, on tensors stacked along a leading seed dimension.

A seed group (``num_seeds=S``, :mod:`torchrl_tg.training.seeds`) runs S agents' networks as one
call wherever it can, both when it collects (:class:`~torchrl_tg.collectors.seeds.StackedActor`,
:class:`~torchrl_tg.collectors.seeds.StackedAdversary`) and when it updates
(:class:`~torchrl_tg.training.seeds.StackedUpdate`, through the fused objective's ``heads=``). This
module is the one implementation of that:

- :class:`StackedHead`: a head (a chain of ``nn.Linear`` and stateless activations, optionally
  ending in ``AddStateIndependentNormalScale``) as one ``torch.baddbmm`` per linear layer over the
  seeds; any other module through ``torch.func.vmap`` of ``torch.func.functional_call``. Its
  parameters come from a mapping ``name -> [S, ...]``: the update's trained stacked leaves, or
  :class:`SeedParams` (the stacks of S seeds' own modules' parameters, for collection);
- :class:`StackedNormalizer`: S :class:`~torchrl_tg.modules.ObservationNormalizer`\\ s applied to
  ``[S, ..., D]`` observations, each seed's rows with its own statistics;
- :class:`StackCache`: the stacks, rebuilt only when one of the seeds' tensors changes (the update's
  write-back, a normaliser update, a checkpoint load), checked once per rollout inside
  :meth:`StackCache.frozen`.

A batched matrix product over the seeds may round differently (in the last bits) from each seed's
own ``F.linear``, which picks other BLAS kernels for its shapes, so a group's networks equal the
seeds' own networks to float32 rounding, not bit for bit; ``tests/test_stacked.py`` holds the
per-seed reference (each seed's own ``nn.Sequential``) and the measured tolerances.

Why hand-written ``baddbmm`` layers and not vmap (the update's first implementation): vmap
re-dispatches each op through its batching rules and ``functional_call`` re-binds every parameter
per call, and on the project's small minibatches that overhead, not arithmetic, is the cost
(``benchmarks/seed_stacking_micro.py``; the numbers are in docs/results/seed_batching/README.md).
"""

from __future__ import annotations

import contextlib
import math
import operator
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from tensordict.nn import AddStateIndependentNormalScale
from tensordict.nn.utils import mappings
from torch import nn
from torch.func import functional_call, vmap

__all__ = ["SeedParams", "StackCache", "StackedHead", "StackedNormalizer", "flat_layers", "layer_plan",
           "no_forward_hooks", "run_layers", "run_stacked_layers"]

_ACTIVATIONS = (nn.Tanh, nn.ReLU, nn.ELU)


def flat_layers(module: nn.Module) -> list[nn.Module] | None:
    """``module``'s layers as a flat list if it is a chain of ``nn.Linear`` (with bias) and
    stateless activations (nested ``nn.Sequential`` allowed), else ``None``.

    Examples:
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import flat_layers
        >>> len(flat_layers(nn.Sequential(nn.Linear(3, 4), nn.Sequential(nn.Tanh(), nn.Linear(4, 1)))))
        3
        >>> flat_layers(nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4))) is None
        True
    """
    mods = list(module) if isinstance(module, nn.Sequential) else [module]
    flat = [x for mod in mods for x in (mod if isinstance(mod, nn.Sequential) else [mod])]
    if not flat or not all(isinstance(x, (nn.Linear, *_ACTIVATIONS)) for x in flat):
        return None
    if any(isinstance(x, nn.Linear) and x.bias is None for x in flat):
        return None
    return flat


def no_forward_hooks(modules: list[nn.Module]) -> bool:
    """Whether calling ``forward`` directly skips nothing: no module or global forward hook."""
    from torch.nn.modules import module as module_mod

    if module_mod._global_forward_hooks or module_mod._global_forward_pre_hooks:
        return False
    return not any(m._forward_hooks or m._forward_pre_hooks for m in modules)


def layer_plan(layers: list[nn.Module]) -> list[tuple[Callable, tuple]] | None:
    """``(fn, extra_args)`` per layer of a flat ``nn.Linear``/activation chain, so that
    ``x = fn(x, *extra_args)`` runs what each module's ``forward`` runs (``F.linear(x, weight, bias)``;
    the activation's own ``forward``), with the weights of the moment. ``None`` if a module has hooks.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import layer_plan, run_layers
        >>> net = nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))
        >>> x = torch.randn(5, 3)
        >>> bool((run_layers(layer_plan(list(net)), x) == net(x)).all())
        True
    """
    if not no_forward_hooks(layers):
        return None
    plan: list[tuple[Callable, tuple]] = []
    for m in layers:
        if isinstance(m, nn.Linear):
            plan.append((F.linear, (m.weight, m.bias)))
        else:
            plan.append((m.forward, ()))
    return plan


def run_layers(plan: list[tuple[Callable, tuple]], x: torch.Tensor) -> torch.Tensor:
    """Runs a :func:`layer_plan` on ``x``."""
    for fn, args in plan:
        x = fn(x, *args)
    return x


class StackCache:
    """Values built from S seeds' tensors, each rebuilt only when one of its tensors changes.

    :meth:`get` ``(name, tensors, build)`` returns ``build()``, cached until one of ``tensors`` is
    written in place (its version counter moves) or replaced by another object. The seeds' weights,
    scales and normaliser statistics change once per batch, not per step, so stacking them once per
    change saves a stack per tensor and step. Inside :meth:`frozen` each name is checked once, on
    its first use, and then trusted: a rollout changes none of them.

    Examples:
        >>> import torch
        >>> from torchrl_tg.modules.stacked import StackCache
        >>> a, b = torch.zeros(2), torch.ones(2)
        >>> cache = StackCache()
        >>> cache.get("ab", [a, b], lambda: torch.stack([a, b])).shape
        torch.Size([2, 2])
        >>> _ = a.add_(5)  # an in-place write: rebuilt on the next get
        >>> float(cache.get("ab", [a, b], lambda: torch.stack([a, b]))[0, 0])
        5.0
    """

    def __init__(self) -> None:
        self._entries: dict[Any, tuple[list[torch.Tensor], list[int], Any]] = {}
        #: inside :meth:`frozen`: the names checked since it was entered
        self._checked: set | None = None

    def get(self, name: Any, tensors: Sequence[torch.Tensor], build: Callable[[], Any]) -> Any:
        checked = self._checked
        if checked is not None and name in checked:
            return self._entries[name][2]
        versions = [t._version for t in tensors]
        hit = self._entries.get(name)
        if hit is None or hit[1] != versions or not all(map(operator.is_, hit[0], tensors)):
            hit = (list(tensors), versions, build())
            self._entries[name] = hit
        if checked is not None:
            checked.add(name)
        return hit[2]

    @contextlib.contextmanager
    def frozen(self):
        """Within it, each cached value is checked against its tensors once, not at every call
        (for a rollout, which changes no weight or statistic)."""
        self._checked = set()
        try:
            yield self
        finally:
            self._checked = None


class SeedParams(Mapping):
    """``name -> [S, ...]``: S modules' parameter ``name`` stacked over the seeds (detached).

    What :class:`StackedHead` reads in collection: the seeds' own modules keep their parameters
    (trained by the update, loaded from checkpoints) and this mapping stacks them when they change
    (:class:`StackCache`).

    Args:
        modules (sequence of nn.Module): one per seed, with the same parameter names and shapes.
        cache (StackCache, optional): where the stacks are kept (shared with the caller's other
            stacks, so one :meth:`StackCache.frozen` covers them); a new one by default.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import SeedParams
        >>> params = SeedParams([nn.Linear(3, 2) for _ in range(4)])
        >>> sorted(params), params["weight"].shape
        (['bias', 'weight'], torch.Size([4, 2, 3]))
    """

    def __init__(self, modules: Sequence[nn.Module], cache: StackCache | None = None) -> None:
        named = [dict(m.named_parameters()) for m in modules]
        if any(d.keys() != named[0].keys() for d in named):
            raise ValueError("SeedParams: the seeds' modules have different parameter names.")
        # the parameter objects, looked up once (updates and checkpoint loads write into them in place)
        self._tensors = {n: [d[n] for d in named] for n in named[0]}
        self.cache = cache if cache is not None else StackCache()

    def __getitem__(self, name: str) -> torch.Tensor:
        tensors = self._tensors[name]
        return self.cache.get(("param", name), tensors, lambda: torch.stack([t.detach() for t in tensors]))

    def __iter__(self) -> Iterator[str]:
        return iter(self._tensors)

    def __len__(self) -> int:
        return len(self._tensors)


class StackedNormalizer:
    """S observation normalisers as one: each seed's rows of ``[S, ..., D]`` with its own statistics.

    Computes what each seed's ``normalizer.normalize`` computes on its rows,
    ``clip((x - mean) / sqrt(var + epsilon))``, elementwise on the stacked tensor, with the
    statistics stacked once per change (:class:`StackCache`).

    Args:
        normalizers (sequence of ObservationNormalizer): one per seed, all with the same ``clip``.
        cache (StackCache, optional): where the stacked statistics are kept.

    Examples:
        >>> import torch
        >>> from torchrl_tg.modules import ObservationNormalizer
        >>> from torchrl_tg.modules.stacked import StackedNormalizer
        >>> norms = [ObservationNormalizer(3) for _ in range(2)]
        >>> norms[1].update(torch.randn(50, 3) * 4 + 1)
        >>> x = torch.randn(2, 5, 3)
        >>> y = StackedNormalizer(norms)(x)
        >>> bool(torch.allclose(y[1], norms[1].normalize(x[1])))
        True
    """

    def __init__(self, normalizers: Sequence[Any], cache: StackCache | None = None) -> None:
        self.normalizers = list(normalizers)
        if len({n.clip for n in self.normalizers}) != 1:
            raise ValueError("StackedNormalizer: the normalisers' clip values differ.")
        self.clip = self.normalizers[0].clip
        self.cache = cache if cache is not None else StackCache()
        # the statistics buffers' dict per seed (updates and loads write the buffers in place; an
        # assigned new buffer lands in the same dict)
        self._stat_dicts = [n.rms._buffers for n in self.normalizers]

    def stats(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, sqrt(var + epsilon))`` stacked over the seeds, shaped to broadcast against
        ``obs`` (``[S, ..., D]``) in the dtype :meth:`__call__` normalises it in (cached)."""
        dtype = obs.dtype if obs.is_floating_point() else torch.get_default_dtype()
        S = len(self.normalizers)
        shape = (S,) + (1,) * (obs.ndim - 2) + (obs.shape[-1],)

        def stack_stats() -> tuple[torch.Tensor, torch.Tensor]:
            stats = [n._cast_stats(dtype, obs.device) for n in self.normalizers]  # what normalize uses
            return (torch.stack([m for m, _ in stats]).reshape(shape),
                    torch.stack([sd for _, sd in stats]).reshape(shape))

        buffers = [d[k] for d in self._stat_dicts for k in ("mean", "var")]
        return self.cache.get(("stats", shape, dtype), buffers, stack_stats)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        dtype = obs.dtype if obs.is_floating_point() else torch.get_default_dtype()
        mean, std = self.stats(obs)
        h = (obs.to(dtype) - mean) / std
        return h.clamp(-self.clip, self.clip) if math.isfinite(self.clip) else h


class StackedHead:
    """``module``'s forward for S seeds at once, on parameters stacked along a leading dimension.

    Args:
        module (nn.Module): the template (one seed's head); only its structure and its non-trained
            attributes are used, never its parameter values.
        params (mapping): ``name -> [S, ...]`` stacked parameters, named as in
            ``module.named_parameters()`` after ``prefix``: the update's trained leaves, or
            :class:`SeedParams` of the seeds' own modules; read at every call.
        prefix (str): the prefix of ``module``'s names in ``params`` (e.g. ``"policy_head."``).

    Calling it on ``x`` ``[S, B, in]`` (or ``[S, in]``: one row per seed) returns what ``module``
    returns for each seed's rows (a tensor, or the tuple of ``AddStateIndependentNormalScale``),
    stacked: ``[S, B, out]`` (or ``[S, out]``). Recognised structures (:func:`flat_layers`,
    optionally ending in an ``AddStateIndependentNormalScale``) run as one ``baddbmm`` per linear
    layer; any other module runs under ``vmap(functional_call(module, ...))`` (:attr:`batched` says
    which). Each seed's output equals its own module's to float32 rounding (``tests/test_stacked.py``).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import SeedParams, StackedHead
        >>> nets = [nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2)) for _ in range(4)]
        >>> head = StackedHead(nets[0], SeedParams(nets))
        >>> x = torch.randn(4, 5, 3)
        >>> y = head(x)
        >>> y.shape, head.batched
        (torch.Size([4, 5, 2]), True)
        >>> bool(torch.allclose(y[2], nets[2](x[2]), atol=1e-6))
        True
        >>> head(x[:, 0]).shape  # one row per seed
        torch.Size([4, 2])
    """

    def __init__(self, module: nn.Module, params: Mapping[str, torch.Tensor], prefix: str = "") -> None:
        self.params, self.prefix = params, prefix
        names = [n for n, _ in module.named_parameters()]
        missing = [prefix + n for n in names if prefix + n not in params]
        if missing:
            raise ValueError(f"StackedHead: no stacked parameter {missing[0]!r}.")
        mods = list(module) if isinstance(module, nn.Sequential) else [module]
        self.scale = mods[-1] if mods and isinstance(mods[-1], AddStateIndependentNormalScale) else None
        chain = flat_layers(nn.Sequential(*mods[:-1])) if self.scale is not None else flat_layers(module)
        #: whether the head runs as batched matmuls (else vmap over the module)
        self.batched = chain is not None and (
            self.scale is None or isinstance(self.scale.state_independent_scale, nn.Parameter))
        if self.batched:
            # each layer's parameter names, found by identity in the template
            ident = {id(p): prefix + n for n, p in module.named_parameters()}
            self._layers = [(layer, ident[id(layer.weight)], ident[id(layer.bias)])
                            if isinstance(layer, nn.Linear) else (layer, None, None) for layer in chain]
            self._scale_name = ident[id(self.scale.state_independent_scale)] if self.scale is not None else None
        else:
            self._names = names
            self._fn = vmap(lambda p, x: functional_call(module, p, (x,)))

    def layer_plan(self) -> list[tuple[Callable | None, torch.Tensor | None, torch.Tensor | None]] | None:
        """The batched layers with the stacked parameters of the moment, for a caller that runs many
        calls on unchanged parameters (a rollout): per layer ``(None, bias[:, None], weight^T)``,
        the arguments of :meth:`__call__`'s ``baddbmm``, or ``(activation.forward, None, None)``.
        :func:`run_stacked_layers` runs it: the same operations as :meth:`__call__` on ``[S, B, in]``
        (or ``[S, in]``), so the same bits. ``None`` when the head is not :attr:`batched`, ends in a
        scale, or a module has forward hooks (which ``forward`` would skip)."""
        if not self.batched or self.scale is not None or not no_forward_hooks([m for m, _, _ in self._layers]):
            return None
        params = self.params
        return [(layer.forward, None, None) if w is None else (None, params[b].unsqueeze(1), params[w].transpose(1, 2))
                for layer, w, b in self._layers]

    def __call__(self, x: torch.Tensor):
        if not self.batched:
            return self._fn({n: self.params[self.prefix + n] for n in self._names}, x)
        params = self.params
        h = x.unsqueeze(1) if x.ndim == 2 else x  # [S, B, in]
        for layer, w, b in self._layers:
            if w is None:
                h = layer(h)
            else:
                h = torch.baddbmm(params[b].unsqueeze(1), h, params[w].transpose(1, 2))
        if x.ndim == 2:
            h = h.squeeze(1)
        if self.scale is None:
            return h
        param = params[self._scale_name]  # [S, *scale_shape]
        param = param.reshape(param.shape[:1] + (1,) * (h.ndim - param.ndim) + param.shape[1:])
        scale = mappings(self.scale.scale_mapping)(param.expand_as(h)).clamp_min(self.scale.scale_lb)
        return h, scale


def stack_layer_plans(plans: Sequence[list[tuple[Callable, tuple]]]) -> list[tuple] | None:
    """Per layer, the :func:`layer_plan` of several networks of one architecture stacked, as
    :meth:`StackedHead.layer_plan` lays it out for :func:`run_stacked_layers`, but with every
    network's parameters: ``(None, bias [N, 1, out], weight [N, out, in])`` per linear layer (index
    the first dim, then ``transpose(1, 2)`` the weight, to run a subset), ``(fn, None, None)`` per
    activation (the first network's: stateless). ``None`` unless every plan has the same layers.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import layer_plan, run_stacked_layers, stack_layer_plans
        >>> nets = [nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2)) for _ in range(3)]
        >>> stacked = stack_layer_plans([layer_plan(list(n)) for n in nets])
        >>> two = [(fn, None, None) if fn else (None, b[[2, 0]], w[[2, 0]].transpose(1, 2)) for fn, b, w in stacked]
        >>> x = torch.randn(2, 5, 3)
        >>> out = run_stacked_layers(two, x)
        >>> torch.allclose(out[0], nets[2](x[0])) and torch.allclose(out[1], nets[0](x[1]))
        True
    """
    first = plans[0]
    if any(len(plan) != len(first) for plan in plans):
        return None
    out: list[tuple] = []
    for k, (fn, args) in enumerate(first):
        layer = [plan[k] for plan in plans]
        if fn is F.linear:
            if any(f is not F.linear or len(a) != 2 or a[1] is None or a[0].shape != args[0].shape
                   for f, a in layer):
                return None
            out.append((None, torch.stack([a[1] for _, a in layer]).unsqueeze(1),
                        torch.stack([a[0] for _, a in layer])))
        else:  # the same stateless activation in every network (same class and settings, no tensors)
            owner = getattr(fn, "__self__", None)
            if not isinstance(owner, nn.Module) or args or any(
                    a or type(getattr(f, "__self__", None)) is not type(owner)
                    or f.__self__.extra_repr() != owner.extra_repr()
                    or any(True for _ in f.__self__.parameters()) or any(True for _ in f.__self__.buffers())
                    for f, a in layer):
                return None
            out.append((fn, None, None))
    return out


def run_stacked_layers(plan: list[tuple[Callable | None, torch.Tensor | None, torch.Tensor | None]],
                       x: torch.Tensor) -> torch.Tensor:
    """Runs a :meth:`StackedHead.layer_plan` on ``x`` ``[S, B, in]`` (or ``[S, in]``: one row per seed).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import SeedParams, StackedHead, run_stacked_layers
        >>> nets = [nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2)) for _ in range(4)]
        >>> head = StackedHead(nets[0], SeedParams(nets))
        >>> x = torch.randn(4, 5, 3)
        >>> bool((run_stacked_layers(head.layer_plan(), x) == head(x)).all())
        True
    """
    h = x.unsqueeze(1) if x.ndim == 2 else x
    for act, bias, weight_t in plan:
        h = act(h) if act is not None else torch.baddbmm(bias, h, weight_t)
    return h.squeeze(1) if x.ndim == 2 else h
