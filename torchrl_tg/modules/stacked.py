"""Networks evaluated on parameters stacked along a leading seed dimension.

A seed group (``num_seeds=S``, :mod:`torchrl_tg.training.seeds`) keeps each trained tensor of its S
agents as one ``[S, ...]`` leaf and runs the fused objective once on ``[S, B, ...]`` minibatch rows.
:class:`StackedHead` is how the objective calls a head (policy, value, adversary network) there: a
chain of ``nn.Linear`` layers and stateless activations becomes one ``torch.baddbmm`` per layer
over the seeds, and any other module is run by ``torch.func.vmap`` of
``torch.func.functional_call`` on that module alone.

Why not vmap the whole objective (the first implementation): vmap re-dispatches each of the
objective's ~100 tensor ops through its batching rules and ``functional_call`` re-binds every
parameter per call; with 64-sample minibatches that overhead, not arithmetic, was the update's cost
(``benchmarks/seed_stacking_micro.py``: ``baddbmm`` layers about 2x faster than vmap at S >= 4).
The objective's maths stays in one place (:class:`~torchrl_tg.objectives.fused.FusedPPOObjective`,
which reduces per seed when given a stack); only the heads are swapped.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict.nn import AddStateIndependentNormalScale
from tensordict.nn.utils import mappings
from torch import nn
from torch.func import functional_call, vmap

__all__ = ["StackedHead", "flat_layers"]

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


class StackedHead:
    """``module``'s forward for S seeds at once, on parameters stacked along a leading dimension.

    Args:
        module (nn.Module): the template (one seed's head); only its structure and its non-trained
            attributes are used, never its parameter values.
        params (mapping): ``name -> [S, ...]`` stacked parameters, named as in
            ``module.named_parameters()`` after ``prefix``.
        prefix (str): the prefix of ``module``'s names in ``params`` (e.g. ``"policy_head."``).

    Calling it on ``x`` ``[S, B, in]`` returns what ``module`` returns for each seed's ``[B, in]``
    (a tensor, or the tuple of ``AddStateIndependentNormalScale``), stacked: ``[S, B, out]``.
    Recognised structures (:func:`flat_layers`, optionally ending in an
    ``AddStateIndependentNormalScale``) run as one ``baddbmm`` per linear layer; any other module
    runs under ``vmap(functional_call(module, ...))`` (:attr:`batched` says which).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl_tg.modules.stacked import StackedHead
        >>> nets = [nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2)) for _ in range(4)]
        >>> params = {n: torch.stack([dict(m.named_parameters())[n] for m in nets]).detach()
        ...           for n, _ in nets[0].named_parameters()}
        >>> head = StackedHead(nets[0], params)
        >>> x = torch.randn(4, 5, 3)
        >>> y = head(x)
        >>> y.shape, head.batched
        (torch.Size([4, 5, 2]), True)
        >>> bool(torch.allclose(y[2], nets[2](x[2]), atol=1e-6))
        True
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

    def __call__(self, x: torch.Tensor):
        if not self.batched:
            return self._fn({n: self.params[self.prefix + n] for n in self._names}, x)
        h = x
        for layer, w, b in self._layers:
            if w is None:
                h = layer(h)
            else:
                h = torch.baddbmm(self.params[b].unsqueeze(1), h, self.params[w].transpose(1, 2))
        if self.scale is None:
            return h
        param = self.params[self._scale_name]  # [S, *scale_shape]
        param = param.reshape(param.shape[:1] + (1,) * (h.ndim - param.ndim) + param.shape[1:])
        scale = mappings(self.scale.scale_mapping)(param.expand_as(h)).clamp_min(self.scale.scale_lb)
        return h, scale
