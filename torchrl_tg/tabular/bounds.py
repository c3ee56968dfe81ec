"""Theorem 5 (performance gap under the optimal KL adversary), checked and corrected.

The thesis states (eq. 3.13)

    max_s |V_pi(s) - V~_pi(s)| <= 2 max_{s,a,s'} R(s,a,s') / (1 - gamma)^2
                                  * max_s sum_a pi(a|s) max_{q in B(s,a)} TV(p(.|s,a), q),

and, after Pinsker's inequality, (A.26) with ``sqrt(2) max R / (1 - gamma)^2 * radius``. Both are
wrong as printed:

1. The proof bounds ``||r_p||_inf`` and ``|sum (p - q) R|`` by ``max R``; that needs
   ``max |R|``. With non-positive rewards ``max R <= 0`` and the printed bound is ``<= 0`` while
   the gap is positive (counterexample in ``docs/tabular.md`` and the tests).
2. Pinsker gives ``TV <= sqrt(KL / 2)``, so the KL form is ``sqrt(2 radius)``, not
   ``sqrt(2) radius``; for small radii the gap grows like ``sqrt(radius)`` and the printed form
   fails even with positive rewards.

The rest of the proof is sound (``2 gamma / (1-gamma)^2 + 2 / (1-gamma) = 2 / (1-gamma)^2``), so
:func:`performance_gap_bound` implements

    2 max|R| / (1 - gamma)^2 * max_s sum_a pi(a|s) max_{KL(q||p(.|s,a)) <= radius} TV(p, q),

with the inner maximum computed exactly (:func:`max_tv_in_kl_ball`) or bounded by Pinsker's
``min(1, sqrt(radius / 2))``. :func:`thesis_performance_gap_bound` returns the printed forms, for
comparison only.

Examples:
    >>> import numpy as np
    >>> from torchrl_tg.tabular import max_tv_in_kl_ball
    >>> round(float(max_tv_in_kl_ball(np.array([0.5, 0.5]), 0.02)), 4)  # Pinsker: 0.1
    0.0997
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Literal

import torch

from .robust_values import _prepare
from .validation import as_tensor, check_radius, like

__all__ = ["max_tv_in_kl_ball", "performance_gap_bound", "thesis_performance_gap_bound"]

_EXACT_MAX_SUPPORT = 12


def _binary_kl(b: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    def xlogy(x, y):
        return torch.where(x > 0, x * (x / y).log(), torch.zeros_like(x))

    return xlogy(b, a) + xlogy(1 - b, (1 - a).clamp_min(1e-300))


def _max_shift(a: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """max {b - a : b in [a, 1], kl(b || a) <= eps} elementwise (0 for a in {0, 1})."""
    inner = (a > 0) & (a < 1)
    a_safe = torch.where(inner, a, torch.full_like(a, 0.5))
    to_one = -a_safe.log() <= eps
    lo, hi = a_safe.clone(), torch.ones_like(a_safe)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        over = _binary_kl(mid, a_safe) > eps
        hi = torch.where(over, mid, hi)
        lo = torch.where(over, lo, mid)
    b = torch.where(to_one, torch.ones_like(lo), lo)
    return torch.where(inner, b - a_safe, torch.zeros_like(a))


def max_tv_in_kl_ball(p: Any, radius: Any, *, method: Literal["auto", "exact", "pinsker"] = "auto"):
    """``max {TV(p, q) : q << p, KL(q || p) <= radius}`` for every row of ``p``.

    For a subset ``A`` of next states with ``p(A) = a``, the largest ``q(A)`` in the ball solves
    the binary problem ``kl(q(A) || a) <= radius`` (data processing, attained by tilting ``p``
    uniformly inside ``A`` and its complement), so the exact value is the maximum of
    ``b*(a) - a`` over the subsets' masses. ``"exact"`` enumerates the subsets of the support
    (at most 12 states); ``"pinsker"`` returns the upper bound ``min(1, sqrt(radius / 2))``.

    Args:
        p: distributions ``[..., S]``.
        radius: KL radius ``>= 0``.

    Keyword Args:
        method: ``"auto"`` (exact when every support has at most 12 states), ``"exact"`` or
            ``"pinsker"``.

    Returns:
        The maximum TV per row ``[...]``, the kind of ``p``.

    Examples:
        >>> import numpy as np
        >>> max_tv_in_kl_ball(np.array([[1.0, 0.0], [0.5, 0.5]]), 10.0).tolist()
        [0.0, 0.5]
    """
    pt = as_tensor(p, "p")
    eps = float(check_radius(radius))
    support = (pt > 0).sum(-1)
    k = int(support.max()) if pt.numel() else 0
    if method not in ("auto", "exact", "pinsker"):
        raise ValueError(f"method: expected 'auto', 'exact' or 'pinsker', got {method!r}")
    if method == "exact" and k > _EXACT_MAX_SUPPORT:
        raise ValueError(f"method='exact': supports of up to {_EXACT_MAX_SUPPORT} states, got {k}")
    use_exact = method == "exact" or (method == "auto" and k <= _EXACT_MAX_SUPPORT)
    if not use_exact:
        out = torch.full(pt.shape[:-1], min(1.0, math.sqrt(eps / 2)), dtype=torch.float64)
        out = torch.where(support <= 1, torch.zeros_like(out), out)
        return like(p, out)
    # sort each row's support to the front and enumerate subsets of the first k entries
    vals = pt.sort(-1, descending=True).values[..., :k]
    masks = torch.tensor(list(itertools.product((0.0, 1.0), repeat=k)), dtype=torch.float64)
    a = vals @ masks.T  # [..., 2^k]
    shift = _max_shift(a.clamp(0.0, 1.0), torch.tensor(eps, dtype=torch.float64))
    return like(p, shift.max(-1).values)


def _gap_pieces(P, R, pi, gamma, radius, terminal, method):
    Pt, Rt, pit, g, term = _prepare(P, R, pi, gamma, terminal)
    if g >= 1.0:
        raise ValueError("gamma: the performance-gap bound needs gamma < 1")
    tv = max_tv_in_kl_ball(Pt, radius, method=method)
    tv = torch.where(term[:, None], torch.zeros_like(tv), tv)
    live = ~term
    r_abs = float(Rt[live].abs().max()) if bool(live.any()) else 0.0
    r_max = float(Rt[live].max()) if bool(live.any()) else 0.0
    mix = (pit * tv).sum(-1).max()
    return g, r_abs, r_max, mix


def performance_gap_bound(
    P: Any, R: Any, pi: Any, gamma: float, radius: Any, terminal: Any = None, *,
    method: Literal["auto", "exact", "pinsker"] = "auto",
):
    """Corrected Theorem 5: a bound on ``max_s |V_pi(s) - V~_pi(s)|`` for the KL ball.

    ``2 max|R| / (1 - gamma)^2 * max_s sum_a pi(a|s) max_{q in B(s,a)} TV(p(.|s,a), q)``, where
    ``V~_pi`` is the value under the worst kernel of :func:`robust_policy_evaluation`. Rewards of
    terminal states' rows are ignored (those states have value 0 and are not perturbed).

    Args:
        P: nominal kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        gamma: discount in ``[0, 1)``.
        radius: KL radius ``>= 0``.
        terminal: terminal states.

    Keyword Args:
        method: how the inner TV maximum is computed (see :func:`max_tv_in_kl_ball`).

    Returns:
        The bound, a 0-d array/tensor of the kind of ``P``.

    Examples:
        >>> import numpy as np
        >>> from torchrl_tg.tabular import (performance_gap_bound, policy_evaluation,
        ...     robust_policy_evaluation)
        >>> P = np.array([[[0.5, 0.5]], [[1.0, 0.0]]]); R = np.array([[[0.0, -1.0]], [[0.0, 0.0]]])
        >>> pi = np.ones((2, 1))
        >>> V = policy_evaluation(P, R, pi, 0.9)[:, 0]
        >>> Vr = robust_policy_evaluation(P, R, pi, 0.9, 0.05)[:, 0]
        >>> gap = np.abs(V - Vr).max()
        >>> bool(gap <= performance_gap_bound(P, R, pi, 0.9, 0.05))
        True
    """
    g, r_abs, _, mix = _gap_pieces(P, R, pi, gamma, radius, terminal, method)
    return like(P, torch.tensor(2.0 * r_abs / (1 - g) ** 2) * mix)


def thesis_performance_gap_bound(
    P: Any, R: Any, pi: Any, gamma: float, radius: Any, terminal: Any = None, *,
    form: Literal["tv", "kl"] = "tv",
):
    """Theorem 5 exactly as printed in the thesis (for comparison; it can fail, see module doc).

    ``form="tv"``: eq. (3.13), ``2 max R / (1-gamma)^2 * max_s sum_a pi max_B TV`` with the signed
    ``max R``. ``form="kl"``: eq. (A.26), ``sqrt(2) max R / (1-gamma)^2 * radius``.

    Examples:
        >>> import numpy as np
        >>> P = np.array([[[0.5, 0.5]], [[1.0, 0.0]]]); R = np.array([[[0.0, -1.0]], [[0.0, 0.0]]])
        >>> float(thesis_performance_gap_bound(P, R, np.ones((2, 1)), 0.9, 0.05))  # max R = 0
        0.0
    """
    if form not in ("tv", "kl"):
        raise ValueError(f"form: expected 'tv' or 'kl', got {form!r}")
    g, _, r_max, mix = _gap_pieces(P, R, pi, gamma, radius, terminal, "auto")
    if form == "tv":
        return like(P, torch.tensor(2.0 * r_max / (1 - g) ** 2) * mix)
    return like(P, torch.tensor(math.sqrt(2.0) * r_max / (1 - g) ** 2 * float(check_radius(radius))))
