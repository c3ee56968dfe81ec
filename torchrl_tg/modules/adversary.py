"""The transition adversary: a state-action-conditioned perturbation of the velocity-noise kernel.

(Over 600 lines because the kernel and the module that parameterises it are one contract: their log-ratio, KL and draws must agree, so they are read and tested together.)

Thesis chapter 3 (Theorems 3 and 4) trains an adversarial transition kernel ``p~_theta(s'|s, a)``
against the nominal one ``p(s'|s, a)``; section 4.3 parameterises it, per velocity dimension, by a
categorical distribution over ``K`` sigma points ``n * std * sqrt(2 ln 2)``. This module implements
that kernel over the velocity noise ``xi`` that :class:`~torchrl_tg.envs.NoisyVelocity` adds, in two
modes (see :class:`TransitionAdversary`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from torchrl_tg._kwargs import check_positive_int, strict_kwargs
from torchrl_tg.modules.normalization import ObservationNormalizer
from torchrl_tg.modules.sigma_points import (
    _cell_tables,
    _truncated_normal_in_cell_cpu,
    cell_index,
    gaussian_log_density,
    log_nominal_cell_probs,
    sample_truncated_normal_in_cell,
    select_cells_cpu,
    thesis_log_nominal_prob,
    validate_sigma_point_args,
)
from torchrl_tg.modules.stacked import flat_layers, layer_plan, no_forward_hooks

__all__ = ["AdversaryNoiseSource", "SigmaPointKernel", "TransitionAdversary", "make_transition_adversary"]

RatioMode = Literal["exact", "thesis"]
_RATIO_MODES = ("exact", "thesis")


def _all_finite(x: torch.Tensor) -> bool:
    """Whether every entry of ``x`` is finite: ``sum(x * 0) == 0`` exactly (a finite entry times 0 is
    0, a NaN or an infinity gives NaN), one fused reduction, about 4x cheaper than
    ``isfinite(x).all()`` on the CPU for a [15, 64, 11] batch."""
    return bool((x * 0).sum() == 0)


def _validate_common(num_sigma_points, std, velocity_dim, ratio_mode) -> tuple[int, float, int]:
    num_sigma_points, std = validate_sigma_point_args(num_sigma_points, std)
    check_positive_int("velocity_dim", velocity_dim)
    if ratio_mode not in _RATIO_MODES:
        raise ValueError(f"ratio_mode must be one of {_RATIO_MODES}, got {ratio_mode!r}.")
    return num_sigma_points, std, velocity_dim


class SigmaPointKernel(torch.distributions.Distribution):
    """The adversary's kernel ``p~_theta(xi | s, a)`` over the noise, independent per dimension.

    ``batch_shape`` is ``[*B, D]`` (one scalar noise per velocity dimension), ``event_shape`` is
    ``[]``: :meth:`log_prob` returns per-dimension values; sum over the last dim for the joint.
    All computations run in ``float64`` and are returned in the logits' dtype.

    Args:
        logits (Tensor): ``[*B, D, K]`` unnormalised log weights ``w_theta`` of the ``K`` cells.
        nominal_logits (Tensor): ``[K]`` log nominal cell probabilities ``log P_nom`` (as stored by
            the adversary; they are renormalised here, so rounding of the stored values cancels).

    Keyword Args:
        std (float): nominal noise standard deviation.
        ratio_mode (str): ``"exact"`` or ``"thesis"`` (see :class:`TransitionAdversary`).

    Examples:
        >>> import torch
        >>> from torchrl_tg.modules.sigma_points import log_nominal_cell_probs
        >>> nominal = log_nominal_cell_probs(9, 0.01, dtype=torch.float32)
        >>> kernel = SigmaPointKernel(torch.randn(4, 2, 9), nominal, std=0.01)
        >>> xi = kernel.sample(generator=torch.Generator().manual_seed(0))
        >>> xi.shape, kernel.log_ratio(xi).shape, kernel.kl_to_nominal().shape
        (torch.Size([4, 2]), torch.Size([4, 2]), torch.Size([4, 2]))
    """

    arg_constraints: dict = {}
    support = torch.distributions.constraints.real
    has_rsample = False

    @strict_kwargs()
    def __init__(
        self,
        logits: torch.Tensor,
        nominal_logits: torch.Tensor,
        *,
        std: float,
        ratio_mode: RatioMode = "exact",
    ) -> None:
        if logits.ndim < 2:
            raise ValueError(f"logits must be shaped [*B, D, K], got {tuple(logits.shape)}.")
        k = logits.shape[-1]
        validate_sigma_point_args(k, std)
        if ratio_mode not in _RATIO_MODES:
            raise ValueError(f"ratio_mode must be one of {_RATIO_MODES}, got {ratio_mode!r}.")
        if nominal_logits.shape != (k,):
            raise ValueError(
                f"nominal_logits must be shaped [{k}], got {tuple(nominal_logits.shape)}."
            )
        self.logits = logits
        self.nominal_logits = nominal_logits
        self.std = float(std)
        self.ratio_mode = ratio_mode
        self.num_sigma_points = k
        super().__init__(batch_shape=logits.shape[:-1], validate_args=False)

    @property
    def out_dtype(self) -> torch.dtype:
        return self.logits.dtype

    @property
    def log_weights(self) -> torch.Tensor:
        """``log w_theta``: ``[*B, D, K]`` log cell probabilities (float64)."""
        return torch.log_softmax(self.logits.to(torch.float64), -1)

    @property
    def log_cell_ratios(self) -> torch.Tensor:
        """``log w_theta(k) - log P_nom(k)`` for every cell, ``[*B, D, K]`` (float64).

        Computed as ``(l - n) - (logsumexp(l) - logsumexp(n))`` on equal-shaped operands, so that
        logits equal to the nominal ones give exactly zero.
        """
        l64 = self.logits.to(torch.float64)
        n64 = self.nominal_logits.to(torch.float64).expand_as(l64).contiguous()
        return (l64 - n64) - (
            torch.logsumexp(l64, -1, keepdim=True) - torch.logsumexp(n64, -1, keepdim=True)
        )

    def cells(self, value: torch.Tensor) -> torch.Tensor:
        """Index of the sigma-point cell of each noise value, ``[*S, *B, D]`` (``int64``)."""
        return cell_index(value, self.num_sigma_points, self.std)

    def _gather(self, table: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
        # table [*B, D, K], cells [*S, *B, D] -> [*S, *B, D]
        table = table.expand(*cells.shape, self.num_sigma_points)
        return table.gather(-1, cells.unsqueeze(-1)).squeeze(-1)

    def log_ratio(self, value: torch.Tensor) -> torch.Tensor:
        """Per-dimension ``log p~_theta(xi) - log p(xi)``, ``[*S, *B, D]``.

        Exact mode: ``log w(cell(xi)) - log P_nom(cell(xi))``; thesis mode:
        ``log w(nearest sigma point) - log Phi-mass[xi - eps, xi + eps]``.
        """
        cells = self.cells(value)
        if self.ratio_mode == "exact":
            out = self._gather(self.log_cell_ratios, cells)
        else:
            out = self._gather(self.log_weights, cells) - thesis_log_nominal_prob(value, self.std)
        return out.to(self.out_dtype)

    def nominal_log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Per-dimension ``log p(xi)``: Gaussian log density (exact) or log interval mass (thesis)."""
        if self.ratio_mode == "exact":
            out = gaussian_log_density(value, self.std)
        else:
            out = thesis_log_nominal_prob(value, self.std)
        return out.to(self.out_dtype)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Per-dimension ``log p~_theta(xi)``; differentiable in the logits.

        Exact mode: ``log N(xi; 0, std) + log w(cell) - log P_nom(cell)`` (a density); thesis mode:
        ``log w(nearest sigma point)`` (a probability of a sigma point).
        """
        cells = self.cells(value)
        if self.ratio_mode == "exact":
            out = gaussian_log_density(value, self.std) + self._gather(self.log_cell_ratios, cells)
        else:
            out = self._gather(self.log_weights, cells)
        return out.to(self.out_dtype)

    def kl_to_nominal(self) -> torch.Tensor:
        """Closed-form per-dimension ``KL(w_theta || P_nom) = sum_k w_k (log w_k - log P_nom(k))``.

        In exact mode this *is* ``KL(p~_theta || p)`` of the densities (the reweighting is
        piecewise constant). In thesis mode it is the KL between the cell marginals, used as the
        regulariser there as well. Shape ``[*B, D]``; differentiable in the logits.
        """
        log_w = self.log_weights
        return (log_w.exp() * self.log_cell_ratios).sum(-1).to(self.out_dtype)

    def entropy(self) -> torch.Tensor:  # pragma: no cover - convenience
        """Entropy of the cell categorical (not of the continuous density), ``[*B, D]``."""
        log_w = self.log_weights
        return -(log_w.exp() * log_w).sum(-1).to(self.out_dtype)

    @torch.no_grad()
    def sample(
        self,
        sample_shape: torch.Size | Sequence[int] = (),
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draws noise ``[*sample_shape, *B, D]`` from ``p~_theta``.

        Exact mode: a cell from ``w_theta``, then the nominal Gaussian truncated to that cell.
        Thesis mode: the sigma point itself (the thesis samples a "bias factor" from the
        categorical and multiplies it by the spacing ``std * sqrt(2 ln 2)``, section 4.2).
        """
        shape = torch.Size(sample_shape) + self.batch_shape
        return self.sample_from_uniforms(self.draw_uniforms(shape, generator), shape)

    @property
    def num_uniforms(self) -> int:
        """How many uniform tensors :meth:`draw_uniforms` draws: the cells', and (exact mode) the
        inverse CDF's inside the cells."""
        return 2 if self.ratio_mode == "exact" else 1

    def draw_uniforms(self, shape: torch.Size | Sequence[int], generator: torch.Generator | None = None,
                      out: Sequence[torch.Tensor] | None = None) -> tuple[torch.Tensor, ...]:
        """The ``float64`` uniforms :meth:`sample` consumes for ``shape``, in its order: the cells',
        then (exact mode) the inverse CDF's inside the cells. A seed group draws them per seed
        from that seed's generator and samples all seeds at once (:meth:`sample_from_uniforms`);
        with ``out`` (:attr:`num_uniforms` float64 tensors of ``shape``, e.g. a seed's rows of
        reusable buffers) they are filled in place, with the same bits as ``torch.rand``."""
        if out is None:
            device = self.logits.device
            out = [torch.empty(tuple(shape), dtype=torch.float64, device=device) for _ in range(self.num_uniforms)]
        for u in out:  # torch.rand is empty(...).uniform_(0, 1)
            u.uniform_(generator=generator)
        return tuple(out)

    def cell_noise(self, uniform: torch.Tensor) -> torch.Tensor:
        """One noise value in each cell, ``[*B, D, K]``, from one uniform per dimension ``[*B, D]``.

        Exact mode: the nominal Gaussian truncated to cell ``k`` at quantile ``uniform`` (the same
        quantile in every cell: with ``uniform ~ U(0, 1)`` entry ``k`` is a draw from ``p`` given
        cell ``k``, which is also ``p~_theta`` given cell ``k``); thesis mode: the sigma points
        (``uniform`` unused). What :mod:`torchrl_tg.objectives.cell_sum` evaluates the critic on.
        """
        k = self.num_sigma_points
        shape = (*uniform.shape, k)
        if self.ratio_mode == "exact":
            cells = torch.arange(k, device=uniform.device).expand(shape)
            return sample_truncated_normal_in_cell(cells, k, self.std, dtype=self.out_dtype,
                                                   uniform=uniform.to(torch.float64).unsqueeze(-1).expand(shape))
        points = _cell_tables(k, self.std, str(uniform.device)).points
        return points.to(self.out_dtype).expand(shape).clone()

    def sample_from_uniforms(self, uniforms: Sequence[torch.Tensor],
                             shape: torch.Size | Sequence[int] | None = None) -> torch.Tensor:
        """:meth:`sample` from given uniforms (:meth:`draw_uniforms`); elementwise, so a batch of
        several seeds' rows gives each row the bits of that row sampled alone."""
        shape = self.batch_shape if shape is None else torch.Size(shape)
        cdf = self.log_weights.exp().cumsum(-1)
        if self.ratio_mode == "exact" and cdf.device.type == "cpu" and shape == self.batch_shape:
            tables = _cell_tables(self.num_sigma_points, self.std, "cpu")
            if not tables.any_underflow and self.out_dtype in (torch.float32, torch.float64):
                # the same comparisons and products on NumPy (see _truncated_normal_in_cell_cpu)
                cells = select_cells_cpu(cdf.numpy(), uniforms[0].numpy(), self.num_sigma_points)
                return _truncated_normal_in_cell_cpu(cells, uniforms[1], tables, self.std, self.out_dtype)
        return self._sample_from_uniforms_torch(cdf, uniforms, shape)

    def _sample_from_uniforms_torch(self, cdf: torch.Tensor, uniforms: Sequence[torch.Tensor],
                                    shape: torch.Size) -> torch.Tensor:
        """The torch path of :meth:`sample_from_uniforms` (any device and mode; the CPU path's reference)."""
        cdf = cdf.expand(*shape, self.num_sigma_points)
        u = uniforms[0] * cdf[..., -1]
        cells = (cdf < u.unsqueeze(-1)).sum(-1).clamp(max=self.num_sigma_points - 1)
        if self.ratio_mode == "exact":
            return sample_truncated_normal_in_cell(
                cells, self.num_sigma_points, self.std, dtype=self.out_dtype, uniform=uniforms[1]
            )
        device = self.logits.device
        points = _cell_tables(self.num_sigma_points, self.std, str(device)).points
        return points[cells].to(self.out_dtype)


class TransitionAdversary(TensorDictModuleBase):
    """Adversarial velocity-noise kernel ``p~_theta(xi | s, a)`` over ``K`` sigma-point cells.

    Reference: thesis chapter 3 (Theorem 3, the transition gradient; Theorem 4, transition
    adjustment sampling) and sections 4.2-4.3 (sigma points ``n * std * sqrt(2 ln 2)``).

    ``network`` maps ``concat(observation, action)`` (the observation first normalised by
    ``normalizer`` if given) to logits ``[*B, D * K]``, reshaped to ``[*B, D, K]``: per velocity
    dimension ``d``, a categorical ``w_theta(. | s, a)`` over the ``K`` cells (cell ``k`` = the
    points nearest sigma point ``k``; boundaries at the midpoints, outer cells unbounded). Noise
    dimensions are independent given ``(s, a)``.

    **Exact mode** (``ratio_mode="exact"``, default). The kernel is a piecewise reweighting of the
    nominal ``N(0, std^2)`` density: ``p~_theta(xi) = p(xi) * w_theta(cell(xi)) / P_nom(cell(xi))``
    with ``P_nom`` the Gaussian mass of the cell. Hence ``rho = p~/p = w(cell) / P_nom(cell)``
    exactly, ``E_p[rho] = 1``, ``KL(p~ || p)`` is the categorical ``KL(w || P_nom)``, sampling is
    "cell from ``w``, then the Gaussian truncated to the cell", and at ``w = P_nom`` (the initial
    state of :func:`make_transition_adversary`) the ratio is exactly 1 and the KL exactly 0.

    **Thesis mode** (``ratio_mode="thesis"``), section 4.3 verbatim: ``p~(xi) = w(nearest sigma
    point)`` and ``p(xi) = `` the Gaussian mass of ``[xi - eps, xi + eps]``,
    ``eps = std * sqrt(2 ln 2) / 4``. The two are probabilities of different events (a whole cell
    vs. an interval half a spacing wide), so the ratio is biased: at ``w = P_nom``,
    ``E_p[rho] = 1.9947`` per dimension and ``E_p[log rho] = 0.639`` (measured by quadrature for
    ``std = 0.01, K = 9``; both are independent of ``std``). The bias compounds: a step with
    ``D`` velocity dimensions has ``E_p[rho_t] = 1.9947^D`` and the cumulative ratio over ``T``
    steps ``1.9947^(D T)``. Samples are the sigma points themselves. The KL written is the same
    categorical ``KL(w || P_nom)`` as in exact mode (thesis mode has no common density to compare).
    The score ``grad log p~_theta(xi) = grad log w(cell(xi))`` is the same in both modes; only the
    ratio weights differ.

    Keys read: ``in_keys[0]`` (``"observation"``, raw), ``in_keys[1]`` (``"action"``), and, if
    present, ``noise_key`` (``("next", "transition_noise")``, ``[*B, D]``). Keys written (see
    ``docs/CONTRACTS.md``): ``"transition_logits"`` ``[*B, D, K]`` and ``"transition_kl"``
    ``[*B, 1]`` always; if the noise is present also ``"transition_log_prob"``,
    ``"nominal_transition_log_prob"``, ``"log_transition_ratio"`` (all ``[*B, 1]``, summed over
    dimensions) and ``"log_transition_ratio_per_dim"`` ``[*B, D]``. ``transition_log_prob``,
    ``log_transition_ratio(_per_dim)``, ``transition_kl`` and ``transition_logits`` carry gradients
    to the network; ``nominal_transition_log_prob`` does not depend on it. Every key is
    configurable: ``in_keys``, ``noise_key`` and ``out_keys`` at construction, or
    :meth:`set_keys` by name (the fields of :attr:`tensor_keys`); a
    :class:`~torchrl_tg.objectives.TGPPOLoss` built on the adversary adopts its keys, and
    ``loss.set_keys(...)`` renames them here too.

    **Cell helpers** (for tensor-level code such as the fused update, which precomputes the network
    input once per batch): :meth:`logits_from_input`, :meth:`cell_log_probs`,
    :meth:`cell_decomposition`, :meth:`log_ratio_from_cell_log_probs`,
    :meth:`kl_from_cell_log_probs`. They compute what :meth:`forward` writes, in the logits' dtype.

    Actions: floating-point actions (continuous, or one-hot floats) are concatenated as they are.
    Integer or boolean actions are read as one-hot if their last dimension has ``num_actions``
    entries and the observation's rank, and otherwise as indices (shape ``[*B]`` or ``[*B, 1]``),
    converted to one-hot floats with ``num_actions`` classes.

    Args:
        network (nn.Module): maps ``[*B, obs_dim + act_dim]`` to ``[*B, D * K]``.

    Keyword Args:
        std (float): the nominal noise standard deviation (the env's). Finite, > 0.
        num_sigma_points (int): ``K``, odd and >= 3. Defaults to 9 (``n = -4..4``).
        velocity_dim (int): ``D``, the number of noisy velocity dimensions, >= 1.
        ratio_mode (str): ``"exact"`` (default) or ``"thesis"``.
        in_keys (pair of NestedKey): observation and action keys.
            Defaults to ``("observation", "action")``.
        noise_key (NestedKey): the realised noise. Defaults to ``("next", "transition_noise")``.
        out_keys (sequence of 6 NestedKey, optional): the written keys, in the order logits,
            log_prob, nominal_log_prob, log_ratio, log_ratio_per_dim, kl (the fields of
            :class:`TransitionAdversary._AcceptedKeys`). Defaults to the names above.
        normalizer (ObservationNormalizer, optional): applied to the observation before ``network``
            (its statistics are not updated here).
        num_actions (int, optional): number of discrete actions, needed for index actions.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tg.modules import make_transition_adversary
        >>> adv = make_transition_adversary(4, 1, velocity_dim=2, std=0.01)
        >>> td = TensorDict(observation=torch.randn(3, 4), action=torch.randn(3, 1), batch_size=[3])
        >>> xi = adv.sample_noise(td, generator=torch.Generator().manual_seed(0))
        >>> td["next", "transition_noise"] = xi
        >>> td = adv(td)
        >>> td["transition_logits"].shape, td["log_transition_ratio"].shape
        (torch.Size([3, 2, 9]), torch.Size([3, 1]))
        >>> bool((td["log_transition_ratio"] == 0).all()), bool((td["transition_kl"] == 0).all())
        (True, True)
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys of the adversary (set with :meth:`TransitionAdversary.set_keys`).

        Attributes:
            observation (NestedKey): raw observation of ``s_t`` (read). Defaults to ``"observation"``.
            action (NestedKey): action ``a_t`` (read). Defaults to ``"action"``.
            noise (NestedKey): realised noise ``xi_t`` (read if present).
                Defaults to ``("next", "transition_noise")``.
            logits (NestedKey): cell logits ``[*B, D, K]``. Defaults to ``"transition_logits"``.
            log_prob (NestedKey): ``log p~_theta(xi_t | s_t, a_t)``. Defaults to ``"transition_log_prob"``.
            nominal_log_prob (NestedKey): ``log p(xi_t | s_t, a_t)``.
                Defaults to ``"nominal_transition_log_prob"``.
            log_ratio (NestedKey): ``log rho_t``. Defaults to ``"log_transition_ratio"``.
            log_ratio_per_dim (NestedKey): per-dimension log ratios ``[*B, D]``.
                Defaults to ``"log_transition_ratio_per_dim"``.
            kl (NestedKey): closed-form ``KL(p~_theta || p)`` per ``(s_t, a_t)``.
                Defaults to ``"transition_kl"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        noise: NestedKey = ("next", "transition_noise")
        logits: NestedKey = "transition_logits"
        log_prob: NestedKey = "transition_log_prob"
        nominal_log_prob: NestedKey = "nominal_transition_log_prob"
        log_ratio: NestedKey = "log_transition_ratio"
        log_ratio_per_dim: NestedKey = "log_transition_ratio_per_dim"
        kl: NestedKey = "transition_kl"

    default_keys = _AcceptedKeys
    _OUT_FIELDS = ("logits", "log_prob", "nominal_log_prob", "log_ratio", "log_ratio_per_dim", "kl")

    @strict_kwargs()
    def __init__(
        self,
        network: nn.Module,
        *,
        std: float,
        num_sigma_points: int = 9,
        velocity_dim: int,
        ratio_mode: RatioMode = "exact",
        in_keys: Sequence[NestedKey] = ("observation", "action"),
        noise_key: NestedKey = ("next", "transition_noise"),
        out_keys: Sequence[NestedKey] | None = None,
        normalizer: ObservationNormalizer | None = None,
        num_actions: int | None = None,
    ) -> None:
        num_sigma_points, std, velocity_dim = _validate_common(
            num_sigma_points, std, velocity_dim, ratio_mode
        )
        if not isinstance(network, nn.Module):
            raise TypeError(f"network must be an nn.Module, got {type(network).__name__}.")
        in_keys = list(in_keys)
        if len(in_keys) != 2:
            raise ValueError(f"in_keys must be (observation_key, action_key), got {in_keys!r}.")
        if out_keys is not None:
            out_keys = list(out_keys)
            if len(out_keys) != len(self._OUT_FIELDS):
                raise ValueError(
                    f"out_keys must name {len(self._OUT_FIELDS)} keys, in the order "
                    f"{', '.join(self._OUT_FIELDS)}; got {out_keys!r}."
                )
        if normalizer is not None and not hasattr(normalizer, "normalize"):
            raise TypeError(
                "normalizer must provide normalize(tensor), e.g. an ObservationNormalizer."
            )
        check_positive_int("num_actions", num_actions, allow_none=True)
        super().__init__()
        self.network = network
        self.normalizer = normalizer
        self.std = std
        self.num_sigma_points = num_sigma_points
        self.velocity_dim = velocity_dim
        self.ratio_mode = ratio_mode
        self.num_actions = num_actions
        self._tensor_keys = self._AcceptedKeys()
        keys = dict(observation=in_keys[0], action=in_keys[1], noise=noise_key)
        if out_keys is not None:
            keys.update(zip(self._OUT_FIELDS, out_keys))
        self.set_keys(**keys)
        self.register_buffer(
            "nominal_logits",
            log_nominal_cell_probs(num_sigma_points, std, dtype=torch.get_default_dtype()),
        )
        # the network's input width (its first layer's in_features; None if it states none), so that
        # an observation of the wrong size is named here rather than failing in a matmul
        self._network_in_features = next(
            (m.in_features for m in network.modules() if isinstance(getattr(m, "in_features", None), int)),
            None,
        )

    # --- keys -----------------------------------------------------------------------------------
    @property
    def tensor_keys(self) -> _AcceptedKeys:
        """The adversary's tensordict keys (a :class:`TransitionAdversary._AcceptedKeys`)."""
        return self._tensor_keys

    def set_keys(self, **kwargs: NestedKey) -> TransitionAdversary:
        """Renames tensordict keys by field name (see :class:`TransitionAdversary._AcceptedKeys`).

        ``in_keys`` and ``out_keys`` follow. Unknown names raise ``ValueError``.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_tg.modules import make_transition_adversary
            >>> adv = make_transition_adversary(3, 1, velocity_dim=1, std=0.1)
            >>> _ = adv.set_keys(kl=("adversary", "kl"), noise="xi")
            >>> adv.in_keys
            ['observation', 'action', 'xi']
            >>> td = TensorDict(observation=torch.randn(2, 3), action=torch.randn(2, 1),
            ...                 xi=torch.zeros(2, 1), batch_size=[2])
            >>> adv(td)["adversary", "kl"].shape
            torch.Size([2, 1])
        """
        accepted = [f.name for f in fields(self._AcceptedKeys)]
        for name, value in kwargs.items():
            if name not in accepted:
                raise ValueError(
                    f"{name!r} is not an accepted tensordict key of {type(self).__name__}; "
                    f"accepted: {', '.join(accepted)}."
                )
            if not isinstance(value, (str, tuple)) or isinstance(value, tuple) and not value:
                raise ValueError(f"key {name}={value!r} must be a NestedKey (str or tuple of str).")
        conf = asdict(self._tensor_keys)
        conf.update({name: unravel_key(value) for name, value in kwargs.items()})
        self._tensor_keys = self._AcceptedKeys(**conf)
        keys = self._tensor_keys
        self.in_keys = [keys.observation, keys.action, keys.noise]
        self.out_keys = [getattr(keys, f) for f in self._OUT_FIELDS]
        return self

    @property
    def noise_key(self) -> NestedKey:
        """Key of the realised noise (``tensor_keys.noise``)."""
        return self._tensor_keys.noise

    @property
    def log_prob_key(self) -> NestedKey:
        """Key of ``log p~_theta(xi | s, a)`` (ProbabilisticTensorDictModule convention)."""
        return self._tensor_keys.log_prob

    # --- inputs ---------------------------------------------------------------------------------
    def _action_features(self, action: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        if action.is_floating_point():
            return action.to(obs.dtype)
        n = self.num_actions
        if n is not None and action.ndim == obs.ndim and action.shape[-1] == n and n > 1:
            return action.to(obs.dtype)  # integer/boolean one-hot
        if action.ndim == obs.ndim:
            if action.shape[-1] != 1:
                raise ValueError(
                    f"integer action of shape {tuple(action.shape)} is neither one-hot with "
                    f"num_actions={n} entries nor an index shaped [*B] or [*B, 1]."
                )
            action = action.squeeze(-1)
        if n is None:
            raise ValueError("index actions need num_actions (the number of discrete actions).")
        return nn.functional.one_hot(action.long(), n).to(obs.dtype)

    def network_input(self, tensordict: TensorDictBase, *, normalized: torch.Tensor | None = None) -> torch.Tensor:
        """``concat(normalised observation, action features)`` for the network, ``[*B, F]``.

        ``normalized``: the observation already normalised by this adversary's own normalizer
        (the actor's output when both share one, see :meth:`noise_source`), used as it is.
        """
        if normalized is not None:
            obs = normalized
        else:
            obs = tensordict.get(self._tensor_keys.observation)
            if not obs.is_floating_point():
                obs = obs.to(torch.get_default_dtype())
            if self.normalizer is not None:
                self._check_observation_size(obs, self.normalizer.mean.shape[-1], "its normalizer's")
                obs = self.normalizer.normalize(obs)
        action = self._action_features(tensordict.get(self._tensor_keys.action), obs)
        if obs.shape[:-1] != action.shape[:-1]:  # (the per-step call has equal shapes: no broadcast)
            batch = torch.broadcast_shapes(obs.shape[:-1], action.shape[:-1])
            obs = obs.expand(*batch, obs.shape[-1])
            action = action.expand(*batch, action.shape[-1])
        width = self._network_in_features
        if width is not None and obs.shape[-1] + action.shape[-1] != width:
            self._check_observation_size(obs, width - action.shape[-1], "the network's")
        return torch.cat([obs, action], -1)

    def _check_observation_size(self, obs: torch.Tensor, expected: int, whose: str) -> None:
        if obs.shape[-1] != expected:
            raise ValueError(
                f"{self._tensor_keys.observation!r} has {obs.shape[-1]} features (shape "
                f"{list(obs.shape)}), but the adversary takes {expected} ({whose} input size): was it "
                "built for another env (make_transition_adversary(observation_dim, ...))?"
            )

    def logits(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Runs the network: logits ``[*B, D, K]``."""
        return self.logits_from_input(self.network_input(tensordict))

    def logits_from_input(self, network_input: torch.Tensor, network=None) -> torch.Tensor:
        """Logits ``[*B, D, K]`` from a precomputed :meth:`network_input` ``[*B, F]``.

        ``network`` stands in for ``self.network`` (a seed group's update passes its
        :class:`~torchrl_tg.modules.StackedHead`, on ``[S, B, F]``).
        """
        out = (self.network if network is None else network)(network_input)
        dk = self.velocity_dim * self.num_sigma_points
        if out.shape[-1] != dk:
            raise ValueError(
                f"network output has last dim {out.shape[-1]}, expected velocity_dim * num_sigma_points = {dk}."
            )
        return out.unflatten(-1, (self.velocity_dim, self.num_sigma_points))

    # --- cell helpers (tensor level) ------------------------------------------------------------
    @staticmethod
    def cell_log_probs(logits: torch.Tensor) -> torch.Tensor:
        """``log w_theta(k | s, a)`` for every cell, ``[*B, D, K]``, in the logits' dtype.

        ``logits - logsumexp(logits)``: the same function as ``log_softmax`` to rounding, and several
        times cheaper forward and backward on the CPU for the K = 9 innermost cells (torch 2.13's
        log_softmax kernel is slow for a short last dimension; benchmarks/adversary_update.py).
        """
        return logits - torch.logsumexp(logits, -1, keepdim=True)

    def nominal_cell_log_probs(self, dtype: torch.dtype | None = None) -> torch.Tensor:
        """``log P_nom(k)``, ``[K]`` (``dtype`` defaults to that of the stored nominal logits)."""
        nominal = self.nominal_logits if dtype is None else self.nominal_logits.to(dtype)
        return torch.log_softmax(nominal, -1)

    @torch.no_grad()
    def cell_decomposition(
        self, logits: torch.Tensor, noise: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Splits the log-ratio of ``noise`` into its cell and a ``theta``-free offset.

        ``log rho_d = log w_theta(cells_d) + offset_d`` per dimension, where ``offset`` depends on
        the noise only (``-log P_nom(cell)`` in exact mode, ``-log Phi-mass[xi +- eps]`` in thesis
        mode): with it, the log-ratio under *new* logits needs only :meth:`cell_log_probs` and
        :meth:`log_ratio_from_cell_log_probs`. No gradient.

        Args:
            logits (Tensor): ``[*B, D, K]``, any parameters (the offset does not depend on them).
            noise (Tensor): ``[*B, D]`` realised noise.

        Returns:
            ``(cells, offset)``: ``int64`` and the noise's dtype, each ``[*B, D]``.
        """
        dist = self.dist_from_logits(logits)
        cells = dist.cells(noise)
        log_w = dist.log_weights.gather(-1, cells.unsqueeze(-1)).squeeze(-1)
        offset = (dist.log_ratio(noise).to(torch.float64) - log_w).to(noise.dtype)
        return cells, offset

    @staticmethod
    def log_ratio_from_cell_log_probs(
        cell_log_probs: torch.Tensor, cells: torch.Tensor, offset: torch.Tensor
    ) -> torch.Tensor:
        """``log rho = sum_d (log w_theta(cells_d) + offset_d)``, ``[*B, 1]`` (see :meth:`cell_decomposition`)."""
        picked = cell_log_probs.gather(-1, cells.unsqueeze(-1)).squeeze(-1)
        return (picked + offset).sum(-1, keepdim=True)

    def kl_from_cell_log_probs(
        self, cell_log_probs: torch.Tensor, nominal_cell_log_probs: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Closed-form ``KL(w_theta || P_nom)`` summed over dimensions, ``[*B, 1]``.

        The same quantity as ``"transition_kl"``, computed in the dtype of ``cell_log_probs``
        (``forward`` computes it in float64). ``nominal_cell_log_probs`` defaults to
        :meth:`nominal_cell_log_probs` in that dtype.

        Examples:
            >>> import torch
            >>> from torchrl_tg.modules import make_transition_adversary
            >>> adv = make_transition_adversary(3, 1, velocity_dim=2, std=0.1)
            >>> x = torch.randn(4, 4)
            >>> kl = adv.kl_from_cell_log_probs(adv.cell_log_probs(adv.logits_from_input(x)))
            >>> kl.shape, bool(kl.abs().max() < 1e-6)  # nominal at initialisation
            (torch.Size([4, 1]), True)
        """
        if nominal_cell_log_probs is None:
            nominal_cell_log_probs = self.nominal_cell_log_probs(cell_log_probs.dtype)
        kl = cell_log_probs.exp() * (cell_log_probs - nominal_cell_log_probs)
        return kl.sum((-1, -2)).unsqueeze(-1)

    def get_dist(self, tensordict: TensorDictBase) -> SigmaPointKernel:
        """The kernel ``p~_theta(. | s, a)`` for the tensordict's observation and action."""
        return self.dist_from_logits(self.logits(tensordict))

    def dist_from_logits(self, logits: torch.Tensor) -> SigmaPointKernel:
        """The kernel for given logits ``[*B, D, K]`` (e.g. stored ``"transition_logits"``)."""
        return SigmaPointKernel(
            logits, self.nominal_logits, std=self.std, ratio_mode=self.ratio_mode
        )

    # --- forward --------------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the kernel's logits and KL, and the noise's log-probabilities and log-ratio.

        Raises:
            ValueError: a non-finite observation or noise (a NaN would otherwise give NaN
                log-probabilities beside a finite log-ratio), noise not shaped ``[*B, D]``, or an
                observation of another size than the adversary takes. One reduction per input and
                call (well under 1% of the forward); the per-step noise source (:meth:`noise_source`)
                is not checked: the simulator gives it finite states.
        """
        keys = self._tensor_keys
        obs = tensordict.get(keys.observation)
        if obs.is_floating_point() and not _all_finite(obs):
            raise ValueError(f"{keys.observation!r} holds non-finite values (NaN or inf): the adversary "
                             "cannot score transitions from it.")
        noise = tensordict.get(keys.noise, None)
        if noise is not None:
            if noise.shape[-1:] != (self.velocity_dim,):
                raise ValueError(
                    f"{keys.noise!r} has shape {tuple(noise.shape)}, expected [*B, {self.velocity_dim}] "
                    f"(velocity_dim={self.velocity_dim})."
                )
            if not _all_finite(noise):
                raise ValueError(f"{keys.noise!r} holds non-finite values (NaN or inf): its cell, "
                                 "log-ratio and log-probability are undefined.")
        logits = self.logits(tensordict)
        dist = self.dist_from_logits(logits)
        tensordict.set(keys.logits, logits)
        tensordict.set(keys.kl, dist.kl_to_nominal().sum(-1, keepdim=True))
        if noise is not None:
            per_dim = dist.log_ratio(noise)
            nominal = dist.nominal_log_prob(noise).sum(-1, keepdim=True)
            log_ratio = per_dim.sum(-1, keepdim=True)
            tensordict.set(keys.log_ratio_per_dim, per_dim)
            tensordict.set(keys.log_ratio, log_ratio)
            tensordict.set(keys.nominal_log_prob, nominal)
            tensordict.set(keys.log_prob, nominal + log_ratio)
        return tensordict

    # --- sampling -------------------------------------------------------------------------------
    @torch.no_grad()
    def sample_noise(
        self, tensordict: TensorDictBase, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Draws ``xi ~ p~_theta(. | s, a)``, ``[*B, D]``, without gradients."""
        return self.get_dist(tensordict).sample(generator=generator)

    def noise_source(
        self, generator: torch.Generator | None = None, *, normalized_observation_key: NestedKey | None = None
    ) -> Callable[[TensorDictBase], torch.Tensor]:
        """A callable ``fn(tensordict) -> Tensor[*B, D]`` sampling ``p~_theta`` (for ``NoisyVelocity``).

        The callable reads the step's root ``observation`` / ``action`` (``s_t, a_t``), runs the
        current network under ``torch.no_grad`` and samples; it holds a reference to this module,
        so it follows later parameter updates. It also takes a plain ``dict`` of the step's tensors
        (what :class:`~torchrl_tg.collectors.VectorCollector` passes, without a TensorDict).

        Keyword Args:
            normalized_observation_key: where the step's inputs carry the observation already
                normalised by *this adversary's* normalizer: the actor's ``"observation_normalized"``
                when actor and adversary share one :class:`ObservationNormalizer` (the training
                graph's default), so the step normalises once. Read when present.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_tg.modules import make_transition_adversary
            >>> adv = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)
            >>> fn = adv.noise_source(torch.Generator().manual_seed(0))
            >>> td = TensorDict(observation=torch.zeros(5, 3), action=torch.zeros(5, 2), batch_size=[5])
            >>> fn(td).shape
            torch.Size([5, 1])
        """

        if normalized_observation_key is not None and self.normalizer is None:
            raise ValueError("normalized_observation_key is set but the adversary has no normalizer")
        return AdversaryNoiseSource(self, generator, normalized_observation_key=normalized_observation_key)


class AdversaryNoiseSource:
    """``fn(inputs) -> Tensor[*B, D]``: draws from ``adversary``'s current kernel (see
    :meth:`TransitionAdversary.noise_source`); ``inputs`` is a TensorDict or a ``dict`` of tensors.
    A class rather than a closure so that a seed group can recognise its members' adversaries and
    call them as one (``collectors.seeds``). The same draws as ``adversary.sample_noise``."""

    #: :class:`~torchrl_tg.collectors.VectorCollector` may call it on a plain ``dict``
    accepts_mappings = True

    def __init__(self, adversary: TransitionAdversary, generator: torch.Generator | None = None, *,
                 normalized_observation_key: NestedKey | None = None) -> None:
        self.adversary = adversary
        self.generator = generator
        self.normalized_observation_key = normalized_observation_key
        #: the per-rollout plan while :meth:`frozen` is active (``None`` otherwise)
        self._plan: _SamplingPlan | None = None

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        """Within it, calls run a plan built once from the adversary's current weights (see
        :class:`_SamplingPlan`), when its network is an MLP on the CPU in exact mode; otherwise the
        usual path. Enter it only around code that changes no weight (one rollout: what
        :class:`~torchrl_tg.collectors.VectorCollector` does)."""
        self._plan = _SamplingPlan.build(self)
        try:
            yield
        finally:
            self._plan = None

    @property
    def std(self) -> float:
        """The nominal noise std the adversary reweights: an env or collector given this source
        checks that it is its own (``envs.noise.check_noise_source``)."""
        return float(self.adversary.std)

    def __call__(self, inputs: TensorDictBase | Mapping[NestedKey, torch.Tensor]) -> torch.Tensor:
        adv, key = self.adversary, self.normalized_observation_key
        plan = self._plan
        if plan is not None:
            if torch.is_grad_enabled():
                with torch.no_grad():
                    out = plan(inputs)
            else:  # the collector's rollout: no context manager per step
                out = plan(inputs)
            if out is not None:
                return out
        with torch.no_grad():
            normalized = inputs.get(key, None) if key is not None else None
            dist = adv.dist_from_logits(adv.logits_from_input(adv.network_input(inputs, normalized=normalized)))
            return dist.sample_from_uniforms(dist.draw_uniforms(dist.batch_shape, self.generator))


class _SamplingPlan:
    """One rollout's :class:`AdversaryNoiseSource` call, with its constants taken once.

    The same operations as the usual path (:meth:`TransitionAdversary.network_input`,
    :meth:`~TransitionAdversary.logits_from_input`, :meth:`SigmaPointKernel.draw_uniforms` and the
    CPU branch of :meth:`SigmaPointKernel.sample_from_uniforms`), on the same tensors in the same
    order, so the same bits and generator draws; without per step: the modules' ``__call__``
    (the layers run as ``F.linear`` and the activations' ``forward`` on the weights of the
    moment), a :class:`SigmaPointKernel` built and validated, the cell tables looked up and two
    uniform buffers allocated (they are reused: nothing returned aliases them). Built for exact
    mode on the CPU with an MLP network; a step it does not cover (no normalised observation
    given, index actions, other widths) returns ``None`` and takes the usual path.
    """

    def __init__(self, source: AdversaryNoiseSource, layers, tables, out_dtype: torch.dtype) -> None:
        adv = source.adversary
        self.key, self.generator = source.normalized_observation_key, source.generator
        self.action_key = adv._tensor_keys.action
        self.layers, self.tables, self.out_dtype = layers, tables, out_dtype
        self.width = adv._network_in_features
        self.dk = adv.velocity_dim * adv.num_sigma_points
        self.shape_dk = (adv.velocity_dim, adv.num_sigma_points)
        self.k, self.std = adv.num_sigma_points, float(adv.std)
        self._uniforms: dict[tuple, tuple[torch.Tensor, np.ndarray, torch.Tensor]] = {}

    @classmethod
    def build(cls, source: AdversaryNoiseSource) -> _SamplingPlan | None:
        adv = source.adversary
        if adv.ratio_mode != "exact" or source.normalized_observation_key is None or adv.normalizer is None:
            return None
        flat = flat_layers(adv.network)
        if flat is None or not no_forward_hooks([adv.network]):
            return None
        layers = layer_plan(flat)
        params = [t for m in flat for t in m.parameters()]
        if layers is None or not params or any(t.device.type != "cpu" for t in params):
            return None
        out_dtype = flat[-1].weight.dtype if isinstance(flat[-1], nn.Linear) else None
        if out_dtype not in (torch.float32, torch.float64) or any(t.dtype != out_dtype for t in params):
            return None
        tables = _cell_tables(adv.num_sigma_points, float(adv.std), "cpu")
        if tables.any_underflow:
            return None
        return cls(source, layers, tables, out_dtype)

    def __call__(self, inputs: TensorDictBase | Mapping[NestedKey, torch.Tensor]) -> torch.Tensor | None:
        obs = inputs.get(self.key, None)
        action = inputs.get(self.action_key, None)
        if (obs is None or action is None or obs.dtype is not self.out_dtype or action.dtype is not obs.dtype
                or obs.shape[:-1] != action.shape[:-1] or obs.shape[-1] + action.shape[-1] != self.width):
            return None
        h = torch.cat([obs, action], -1)  # network_input's concatenation
        for fn, args in self.layers:
            h = fn(h, *args)
        if h.shape[-1] != self.dk:
            return None
        logits = h.unflatten(-1, self.shape_dk)
        # SigmaPointKernel.sample_from_uniforms(draw_uniforms(batch_shape)), CPU branch;
        # log_softmax(dtype=float64) casts first, as log_softmax(logits.to(float64)) does
        cdf = torch.log_softmax(logits, -1, dtype=torch.float64).exp_().cumsum(-1)
        shape = logits.shape[:-1]
        buffers = self._uniforms.get(shape)
        if buffers is None:
            both = torch.empty((2, *shape), dtype=torch.float64)
            buffers = self._uniforms[shape] = (both, both[0].numpy(), both[1])
        both, u_cells, u_in = buffers
        # the cells' uniforms, then the in-cell ones: CPU uniform_ fills a tensor element by element
        # from the generator, so one call on the [2, *B, D] buffer draws what two calls draw
        both.uniform_(generator=self.generator)
        cells = select_cells_cpu(cdf.numpy(), u_cells, self.k)
        return _truncated_normal_in_cell_cpu(cells, u_in, self.tables, self.std, self.out_dtype)


@strict_kwargs()
def make_transition_adversary(
    observation_dim: int,
    action_dim: int,
    velocity_dim: int,
    *,
    std: float,
    num_sigma_points: int = 9,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: type[nn.Module] = nn.Tanh,
    ratio_mode: RatioMode = "exact",
    normalizer: ObservationNormalizer | None = None,
    device: torch.device | str | None = None,
) -> TransitionAdversary:
    """Builds a :class:`TransitionAdversary` with an MLP initialised at the nominal kernel.

    The MLP maps ``observation_dim + action_dim`` inputs through ``hidden_sizes`` (each followed by
    ``activation``) to ``velocity_dim * num_sigma_points`` logits. Its last layer has zero weights
    and bias ``log P_nom`` tiled over the dimensions, so at initialisation ``w_theta = P_nom`` for
    every input: in exact mode the ratio is exactly 1 and the KL exactly 0.

    Args:
        observation_dim (int): observation size.
        action_dim (int): action size; for discrete actions, the number of actions (index or
            one-hot actions are both accepted, see :class:`TransitionAdversary`).
        velocity_dim (int): number of noisy velocity dimensions ``D``.

    Keyword Args:
        std, num_sigma_points, ratio_mode, normalizer: as :class:`TransitionAdversary`.
        hidden_sizes (sequence of int): hidden layer widths. Defaults to ``(64, 64)``.
        activation (type): activation class. Defaults to ``torch.nn.Tanh``.
        device: parameter device.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> adv = make_transition_adversary(4, 2, velocity_dim=2, std=0.05)  # CartPole-like
        >>> td = TensorDict(observation=torch.randn(6, 4), action=torch.randint(2, (6,)),
        ...                 batch_size=[6])
        >>> td["next", "transition_noise"] = 0.05 * torch.randn(6, 2)
        >>> adv(td)["transition_log_prob"].shape
        torch.Size([6, 1])
    """
    num_sigma_points, std, velocity_dim = _validate_common(
        num_sigma_points, std, velocity_dim, ratio_mode
    )
    check_positive_int("observation_dim", observation_dim)
    check_positive_int("action_dim", action_dim)
    hidden_sizes = list(hidden_sizes)
    if any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be positive integers, got {hidden_sizes!r}.")
    layers: list[nn.Module] = []
    width = observation_dim + action_dim
    for h in hidden_sizes:
        layers += [nn.Linear(width, h, device=device), activation()]
        width = h
    last = nn.Linear(width, velocity_dim * num_sigma_points, device=device)
    nominal = log_nominal_cell_probs(
        num_sigma_points, std, dtype=torch.get_default_dtype(), device=device
    )
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(nominal.repeat(velocity_dim))
    layers.append(last)
    adversary = TransitionAdversary(
        nn.Sequential(*layers),
        std=std,
        num_sigma_points=num_sigma_points,
        velocity_dim=velocity_dim,
        ratio_mode=ratio_mode,
        normalizer=normalizer,
        num_actions=action_dim,
    )
    return adversary.to(device) if device is not None else adversary
