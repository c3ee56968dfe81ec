"""Batched inner problems of KL-robust Bellman operators.

For each row (one (s, a) pair) with nominal distribution ``p`` over next states and a vector ``g``
(``g(s') = R(s, a, s') + gamma V(s')``), the KL-constrained adversary solves

    min_{q << p, KL(q || p) <= radius}  sum_s' q(s') g(s').

By convex duality (Nilim & El Ghaoui 2005; Hu & Hong 2013) the minimum equals

    max_{lambda >= 0}  -lambda log E_p[exp(-g / lambda)] - lambda radius,

whose derivative in lambda is ``KL(q_lambda || p) - radius`` with ``q_lambda`` proportional to
``p exp(-g / lambda)``. So the optimum is the exponential tilt ``q_lambda*`` whose KL divergence
equals ``radius``; :func:`kl_robust_backup` finds ``t = 1 / lambda`` for every row at once by a
safeguarded Newton iteration on ``log KL(q_t || p) = log radius`` in ``log t`` (with a bisection
fallback), in torch float64. Edge cases are exact:

- ``radius == 0``: ``q = p``;
- ``g`` constant on the support of ``p``: ``q = p``;
- ``radius >= -log p(argmin g)`` (the KL of ``p`` conditioned on the minimisers): ``lambda* = 0``
  and the minimum is ``min`` of ``g`` over the support, attained by that conditional.

The penalised version (the adversary pays ``beta * KL``) has the closed form
``-beta log E_p[exp(-g / beta)]`` with minimiser ``q`` proportional to ``p exp(-g / beta)``
(:func:`kl_penalized_backup`).

Examples:
    >>> import numpy as np
    >>> from torchrl_tg.tabular.dual import kl_robust_backup
    >>> p = np.array([0.5, 0.5]); g = np.array([0.0, 1.0])
    >>> value, q = kl_robust_backup(p, g, radius=0.1)
    >>> round(float(value), 4), np.round(q, 4).tolist()
    (0.2802, [0.7198, 0.2802])
    >>> float(kl_robust_backup(p, g, radius=1.0)[0])  # -log p(argmin g) = 0.693 <= 1
    0.0
"""

from __future__ import annotations

import math
from typing import Any

import torch

from .validation import ROW_TOL, as_tensor, check_beta, check_radius, like

__all__ = ["kl_dual_objective", "kl_penalized_backup", "kl_robust_backup"]

# bracket for the normalised inverse temperature t * (max g - min g)
_LOG_T_LO = math.log(1e-9)
_LOG_T_HI = math.log(1e12)


def _check_rows(p: torch.Tensor, g: torch.Tensor) -> None:
    if p.shape != g.shape or p.ndim == 0:
        raise ValueError(f"p and g: expected equal shapes [..., S], got {list(p.shape)} and {list(g.shape)}")
    if bool((p < 0).any()):
        raise ValueError("p: negative entries")
    if bool(((p.sum(-1) - 1).abs() > ROW_TOL).any()):
        raise ValueError(f"p: rows must sum to 1 (within {ROW_TOL:g})")


def _tilt(p: torch.Tensor, hn: torch.Tensor, log_t: torch.Tensor):
    """Moments of the tilt q_t ~ p exp(-t hn): (unnormalised w, Z, KL(q_t||p), d KL / d log t).

    ``hn`` lies in [0, 1] on the support, so ``exp(-t hn) <= 1`` and ``Z >= p(argmin) > 0``: no
    overflow, one exp per entry, and ``q_t`` is only formed once at the end.
    """
    t = log_t.exp()
    w = p * torch.exp(-t[..., None] * hn)
    z = w.sum(-1)
    wh = w * hn
    m1 = wh.sum(-1) / z
    m2 = torch.einsum("...i,...i->...", wh, hn) / z
    kl = -t * m1 - z.log()
    return w, z, kl, t * t * (m2 - m1 * m1).clamp_min(0.0)


def _robust_rows(
    p: torch.Tensor, g: torch.Tensor, radius: torch.Tensor, rtol: float, max_iter: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Row-wise KL-robust minimum on tensors: returns (value, q, lambda)."""
    support = p > 0
    inf = torch.tensor(float("inf"), dtype=g.dtype, device=g.device)
    g_sup = torch.where(support, g, inf)
    m = g_sup.min(-1).values
    h = torch.where(support, g - m[..., None], torch.zeros_like(g))
    span = h.max(-1).values
    tie = support & (h <= 1e-12 * span[..., None])
    p_tie = (p * tie).sum(-1)
    kl_max = -torch.log(p_tie)
    saturated = radius >= kl_max  # includes constant g (kl_max == 0)
    zero = (radius <= 0) & ~saturated
    active = ~(saturated | zero)

    q = p.clone()
    lam = torch.full_like(m, float("inf"))
    q_sat = torch.where(tie, p, torch.zeros_like(p)) / p_tie[..., None]
    q = torch.where(saturated[..., None], q_sat, q)
    lam = torch.where(saturated, torch.zeros_like(lam), lam)

    if bool(active.any()):
        every = bool(active.all())
        idx = None if every else torch.nonzero(active).squeeze(-1)

        def pick(x):
            return x if every else x[idx]

        pa, eps, sa = pick(p), pick(radius), pick(span)
        hn = pick(h) / sa[..., None]
        c = (pa * hn).sum(-1)
        var_p = (pa * hn * hn).sum(-1) - c * c
        lo = torch.full_like(eps, _LOG_T_LO)
        hi = torch.full_like(eps, _LOG_T_HI)
        u = (0.5 * torch.log(2 * eps / var_p.clamp_min(1e-300))).clamp(_LOG_T_LO + 1, _LOG_T_HI - 1)
        log_eps = eps.log()
        converged = False
        for _ in range(max_iter):
            w, z, kl, dkl = _tilt(pa, hn, u)
            over = kl > eps
            hi = torch.where(over, u, hi)
            lo = torch.where(over, lo, u)
            done = ((kl - eps).abs() <= rtol * eps) | ((hi - lo) < 1e-13)
            if bool(done.all()):
                converged = True
                break
            pos = kl > 0
            psi = torch.where(pos, kl.clamp_min(1e-300).log() - log_eps, torch.zeros_like(kl))
            dpsi = torch.where(pos, dkl / kl.clamp_min(1e-300), torch.zeros_like(kl))
            step = torch.where(dpsi > 0, psi / dpsi.clamp_min(1e-300), torch.zeros_like(psi))
            u_new = u - step
            bad = ~pos | (dpsi <= 0) | (u_new <= lo) | (u_new >= hi) | ~torch.isfinite(u_new)
            u_new = torch.where(bad, 0.5 * (lo + hi), u_new)
            u = torch.where(done, u, u_new)
        if not converged:
            w, z, kl, _ = _tilt(pa, hn, u)
        qa = w / z[..., None]
        if every:
            q, lam = qa, sa / u.exp()
        else:
            q[idx] = qa
            lam[idx] = sa / u.exp()

    value = torch.where(support, q * g, torch.zeros_like(g)).sum(-1)
    return value, q, lam


def kl_robust_backup(
    p: Any,
    g: Any,
    radius: Any,
    *,
    maximize: bool = False,
    rtol: float = 1e-10,
    max_iter: int = 100,
    return_multiplier: bool = False,
):
    """Solves ``min_{KL(q||p) <= radius} q . g`` for every row of ``p`` at once.

    Args:
        p: nominal distributions, shape ``[..., S]`` (rows sum to 1).
        g: values of the next states, same shape as ``p``.
        radius: KL radius, a scalar or one per row (shape ``[...]``), ``>= 0``.

    Keyword Args:
        maximize: solve the optimistic problem ``max q . g`` instead.
        rtol: relative tolerance on ``KL(q||p) = radius`` for the interior case.
        max_iter: maximum number of safeguarded Newton iterations.
        return_multiplier: also return the dual variable ``lambda`` per row (``0`` when the
            constraint is slack at the minimum over the support, ``inf`` when ``q = p``).

    Returns:
        ``(value, q)`` (and ``lambda`` when asked): the minimum per row, shape ``[...]``, and the
        minimising distribution, shape ``[..., S]``, an exponential tilt of ``p``; the same array
        kind as ``p``.

    Examples:
        >>> import torch
        >>> p = torch.tensor([[0.2, 0.2, 0.6], [0.5, 0.5, 0.0]], dtype=torch.float64)
        >>> g = torch.tensor([[0.0, -0.3, 1.0], [1.0, 1.0, -5.0]], dtype=torch.float64)
        >>> value, q = kl_robust_backup(p, g, 0.05)
        >>> value.round(decimals=4).tolist()  # the second row: constant g on the support
        [0.3561, 1.0]
        >>> kl = (q[0] * (q[0] / p[0]).log()).sum()
        >>> round(float(kl), 8)
        0.05
    """
    pt, gt = as_tensor(p, "p"), as_tensor(g, "g")
    _check_rows(pt, gt)
    rt = check_radius(radius).to(pt.device)
    rt = rt.expand(pt.shape[:-1]) if rt.ndim == 0 else rt
    if tuple(rt.shape) != tuple(pt.shape[:-1]):
        raise ValueError(f"radius: expected a scalar or shape {list(pt.shape[:-1])}, got {list(rt.shape)}")
    batch = pt.shape[:-1]
    S = pt.shape[-1]
    pf, gf, rf = pt.reshape(-1, S), gt.reshape(-1, S), rt.reshape(-1).contiguous()
    sign = -1.0 if maximize else 1.0
    value, q, lam = _robust_rows(pf, sign * gf, rf, rtol, max_iter)
    value = sign * value
    out = (like(p, value.reshape(batch)), like(p, q.reshape(pt.shape)))
    if return_multiplier:
        out = out + (like(p, lam.reshape(batch)),)
    return out


def kl_penalized_backup(p: Any, g: Any, beta: float, *, maximize: bool = False):
    """Closed-form KL-penalised inner problem ``min_q q . g + beta KL(q || p)``.

    Args:
        p: nominal distributions ``[..., S]``.
        g: values, same shape.
        beta: KL weight ``> 0``.

    Keyword Args:
        maximize: solve ``max_q q . g - beta KL(q || p)`` instead.

    Returns:
        ``(value, q)`` with ``value = -beta log E_p[exp(-g / beta)]`` (``+beta log E_p[exp(g /
        beta)]`` when maximising) and ``q`` proportional to ``p exp(-g / beta)``.

    Examples:
        >>> import numpy as np
        >>> value, q = kl_penalized_backup(np.array([0.5, 0.5]), np.array([0.0, 1.0]), beta=1.0)
        >>> round(float(value), 4), np.round(q, 4).tolist()
        (0.3799, [0.7311, 0.2689])
    """
    pt, gt = as_tensor(p, "p"), as_tensor(g, "g")
    _check_rows(pt, gt)
    b = check_beta(beta)
    sign = -1.0 if maximize else 1.0
    logp = torch.where(pt > 0, pt.log(), torch.full_like(pt, float("-inf")))
    a = logp - sign * torch.where(pt > 0, gt, torch.zeros_like(gt)) / b
    log_z = torch.logsumexp(a, dim=-1)
    q = torch.exp(a - log_z[..., None])
    value = -sign * b * log_z
    return like(p, value), like(p, q)


def kl_dual_objective(p: Any, g: Any, radius: Any, lam: Any):
    """The dual function ``-lambda log E_p[exp(-g / lambda)] - lambda radius`` (a lower bound).

    Any ``lambda > 0`` gives a lower bound on the robust minimum; its maximum equals it.

    Examples:
        >>> import numpy as np
        >>> p = np.array([0.5, 0.5]); g = np.array([0.0, 1.0])
        >>> bool(kl_dual_objective(p, g, 0.1, 2.0) <= kl_robust_backup(p, g, 0.1)[0] + 1e-12)
        True
    """
    pt, gt = as_tensor(p, "p"), as_tensor(g, "g")
    rt, lt = as_tensor(radius, "radius"), as_tensor(lam, "lam")
    logp = torch.where(pt > 0, pt.log(), torch.full_like(pt, float("-inf")))
    val = -lt * torch.logsumexp(logp - torch.where(pt > 0, gt, 0.0) / lt[..., None], dim=-1) - lt * rt
    return like(p, val)
