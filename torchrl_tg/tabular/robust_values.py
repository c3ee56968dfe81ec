"""Exact values of a tabular policy: nominal, KL-robust and KL-penalised policy evaluation.

Conventions: kernel ``P[s, a, s']``, reward ``R[s, a, s']`` (or ``R[s, a]``), policy ``pi[s, a]``,
discount ``gamma`` in ``[0, 1]`` (``gamma = 1`` needs every evaluated kernel to reach a terminal
state), optional ``terminal`` states (absorbing, value 0; the reward of entering them counts).

- :func:`policy_evaluation`: ``Q = r + gamma P V`` by one linear solve (Theorem 1 of the thesis).
- :func:`robust_policy_evaluation`: the fixed point of the robust Bellman operator of Theorem 2 for
  the (s, a)-rectangular ball ``{q << p(.|s,a): KL(q || p(.|s,a)) <= radius}``; each inner minimum
  is solved exactly through its one-dimensional dual (:mod:`torchrl_tg.tabular.dual`), and the
  fixed point by Howard-style iteration (exact evaluation of the current worst-case kernel,
  falling back to plain Bellman sweeps when that kernel does not terminate).
- :func:`penalized_policy_evaluation`: the soft version in which the adversary pays
  ``beta * KL(q || p)`` at every step (the thesis's Objective 2); its operator is
  ``-beta log E_p[exp(-(R + gamma V) / beta)]``.

Examples:
    >>> import numpy as np
    >>> from torchrl_tg.tabular import policy_evaluation, robust_policy_evaluation
    >>> P = np.array([[[0.5, 0.5]], [[0.0, 1.0]]])  # state 1 is terminal
    >>> R = np.array([[[0.0, 1.0]], [[0.0, 0.0]]])
    >>> pi = np.ones((2, 1))
    >>> policy_evaluation(P, R, pi, gamma=1.0, terminal=[1]).round(4).tolist()
    [[1.0], [0.0]]
    >>> Q = robust_policy_evaluation(P, R, pi, gamma=0.9, radius=0.1, terminal=[1])
    >>> bool(Q[0, 0] < policy_evaluation(P, R, pi, 0.9, terminal=[1])[0, 0])
    True
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from .dual import _robust_rows
from .validation import (
    check_beta,
    check_gamma,
    check_kernel,
    check_policy,
    check_radius,
    check_reward,
    check_terminal,
    like,
)

__all__ = [
    "penalized_adversary",
    "penalized_policy_evaluation",
    "policy_evaluation",
    "robust_policy_evaluation",
    "worst_case_kernel",
]


class NonTerminatingError(ValueError):
    """Raised when ``gamma = 1`` and the evaluated chain does not reach a terminal state."""


def _prepare(P, R, pi, gamma, terminal):
    Pt = check_kernel(P)
    S, A, _ = Pt.shape
    Rt = check_reward(R, S, A).to(Pt.device)
    pit = check_policy(pi, S, A).to(Pt.device) if pi is not None else None
    g = check_gamma(gamma)
    term = check_terminal(terminal, S).to(Pt.device)
    return Pt, Rt, pit, g, term


def _evaluate_v(P: torch.Tensor, R: torch.Tensor, pi: torch.Tensor, gamma: float, term: torch.Tensor) -> torch.Tensor:
    """State values of ``pi`` under kernel ``P`` (terminal states have value 0)."""
    S = P.shape[0]
    r_sa = (P * R).sum(-1)
    r_pi = (pi * r_sa).sum(-1)
    P_pi = torch.einsum("sa,sat->st", pi, P)
    keep = ~term
    M = torch.eye(int(keep.sum()), dtype=P.dtype, device=P.device) - gamma * P_pi[keep][:, keep]
    V = torch.zeros(S, dtype=P.dtype, device=P.device)
    if M.shape[0] == 0:
        return V
    if gamma >= 1.0 and float(torch.linalg.cond(M)) > 1e12:
        raise NonTerminatingError(
            "policy_evaluation: with gamma = 1 the chain under this policy and kernel does not "
            "reach a terminal state from every state (I - P_pi is singular)"
        )
    sol, info = torch.linalg.solve_ex(M, r_pi[keep])
    if int(info) != 0 or not bool(torch.isfinite(sol).all()):
        raise NonTerminatingError("policy_evaluation: the linear system I - gamma P_pi is singular")
    V[keep] = sol
    return V


def _q_from_v(P, R, V, gamma, term):
    Q = (P * (R + gamma * V[None, None, :])).sum(-1)
    return torch.where(term[:, None], torch.zeros_like(Q), Q)


def policy_evaluation(P: Any, R: Any, pi: Any, gamma: float, terminal: Any = None):
    """Exact action values ``Q[s, a]`` of ``pi`` under ``P`` (one linear solve).

    Args:
        P: kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        gamma: discount in ``[0, 1]``.
        terminal: terminal states (mask ``[S]`` or indices), value 0.

    Returns:
        ``Q`` of shape ``[S, A]``, the same array kind as ``P``.

    Raises:
        ValueError: on invalid inputs, or when ``gamma = 1`` and the chain does not terminate.

    Examples:
        >>> from torchrl_tg.tabular import make_frozenlake, policy_evaluation
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})  # down at 0, right at 2
        >>> Q = policy_evaluation(lake.P, lake.R, pi, 1.0, lake.terminal)
        >>> round(float(Q[0, 1]), 6), round(float(Q[2, 2]), 6)
        (0.6, 0.9)
    """
    Pt, Rt, pit, g, term = _prepare(P, R, pi, gamma, terminal)
    V = _evaluate_v(Pt, Rt, pit, g, term)
    return like(P, _q_from_v(Pt, Rt, V, g, term))


Backup = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def _solve_fixed_point(
    Pt, Rt, pit, gamma, term, backup: Backup, *, maximize: bool,
    tol: float, max_iter: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fixed point of ``Q = backup(R + gamma V)`` by Howard-style iteration.

    ``backup(g)`` returns ``(value [S, A], kernel [S, A, S], cost [S, A, S])`` where ``cost`` is
    the extra reward the kernel carries when evaluated exactly (``beta log(q/p)`` when penalised).
    """
    V = _evaluate_v(Pt, Rt, pit, gamma, term)
    sign = -1.0 if maximize else 1.0
    for _ in range(max_iter):
        value, q, cost = backup(Rt + gamma * V[None, None, :])
        TQ = torch.where(term[:, None], torch.zeros_like(value), value)
        TV = (pit * TQ).sum(-1)
        if float((TV - V).abs().max()) <= tol:
            return TQ, q
        try:
            V_new = _evaluate_v(q, Rt + cost, pit, gamma, term)
            # exact evaluation of the improving kernel is monotone; guard against round-off
            if float((sign * (V_new - TV)).max()) > 1e-9 * (1 + float(TV.abs().max())):
                V_new = TV
        except NonTerminatingError:
            V_new = TV
        V = V_new
    raise RuntimeError(
        f"robust evaluation did not converge in {max_iter} iterations (tol {tol:g}); with gamma = 1 "
        "the adversary may be able to delay termination indefinitely (unbounded or non-unique value): "
        "use gamma < 1 or a step limit"
    )


def _robust_backup(Pt: torch.Tensor, radius: torch.Tensor, maximize: bool) -> Backup:
    S, A, _ = Pt.shape
    sign = -1.0 if maximize else 1.0
    flat_p = Pt.reshape(S * A, S)
    flat_r = radius.expand(S, A).reshape(-1).contiguous() if radius.ndim else radius.expand(S * A).contiguous()

    def backup(g):
        v, q, _ = _robust_rows(flat_p, sign * g.reshape(S * A, S), flat_r, 1e-10, 100)
        return sign * v.reshape(S, A), q.reshape(S, A, S), torch.zeros_like(g)

    return backup


def _penalized_backup(Pt: torch.Tensor, beta: float, maximize: bool) -> Backup:
    sign = -1.0 if maximize else 1.0
    logp = torch.where(Pt > 0, Pt.log(), torch.full_like(Pt, float("-inf")))

    def backup(g):
        a = logp - sign * torch.where(Pt > 0, g, torch.zeros_like(g)) / beta
        log_z = torch.logsumexp(a, dim=-1)
        log_ratio = a - log_z[..., None]  # log(q / p) + log p
        q = log_ratio.exp()
        cost = torch.where(Pt > 0, sign * beta * (log_ratio - logp), torch.zeros_like(g))
        return -sign * beta * log_z, q, cost

    return backup


def robust_policy_evaluation(
    P: Any, R: Any, pi: Any, gamma: float, radius: Any, terminal: Any = None, *,
    maximize: bool = False, tol: float = 1e-10, max_iter: int = 10_000, return_kernel: bool = False,
):
    """Action values of ``pi`` against the worst kernel in the (s, a)-rectangular KL ball.

    Solves ``Q(s, a) = min_{KL(q || p(.|s,a)) <= radius} sum_s' q(s') [R(s,a,s') + gamma V(s')]``
    with ``V(s) = sum_a pi(a|s) Q(s, a)`` (Theorem 2).

    Args:
        P: nominal kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        gamma: discount in ``[0, 1]``.
        radius: KL radius ``>= 0`` (a scalar or one per (s, a), shape ``[S, A]``).
        terminal: terminal states (mask or indices).

    Keyword Args:
        maximize: the optimistic (best-case) kernel instead of the worst case.
        tol: sup-norm tolerance on the Bellman residual of ``V``.
        max_iter: maximum number of outer iterations.
        return_kernel: also return the minimising kernel.

    Returns:
        ``Q`` ``[S, A]`` (and the kernel ``[S, A, S]`` when asked), the array kind of ``P``.

    Examples:
        >>> from torchrl_tg.tabular import make_frozenlake, robust_policy_evaluation
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> Q = robust_policy_evaluation(lake.P, lake.R, pi, 1.0, 0.0, lake.terminal)
        >>> round(float(Q[0, 1]), 6)  # radius 0 is the nominal value
        0.6
    """
    Pt, Rt, pit, g, term = _prepare(P, R, pi, gamma, terminal)
    rt = check_radius(radius).to(Pt.device)
    if rt.ndim not in (0, 2) or (rt.ndim == 2 and tuple(rt.shape) != tuple(Pt.shape[:2])):
        raise ValueError(f"radius: expected a scalar or shape {list(Pt.shape[:2])}, got {list(rt.shape)}")
    return _evaluate(P, Pt, Rt, pit, g, term, _robust_backup(Pt, rt, maximize), maximize=maximize, tol=tol,
                     max_iter=max_iter, return_kernel=return_kernel)


def _evaluate(P: Any, Pt, Rt, pit, g, term, backup, *, maximize: bool, tol: float, max_iter: int,
              return_kernel: bool):
    """The fixed point of ``backup`` as the caller's array type; with ``return_kernel`` also the
    kernel it chose (the nominal one at terminal states)."""
    Q, q = _solve_fixed_point(Pt, Rt, pit, g, term, backup, maximize=maximize, tol=tol, max_iter=max_iter)
    if return_kernel:
        q = torch.where(term[:, None, None], Pt, q)
        return like(P, Q), like(P, q)
    return like(P, Q)


def worst_case_kernel(
    P: Any, R: Any, pi: Any, gamma: float, radius: Any, terminal: Any = None, *, maximize: bool = False
):
    """The minimising kernel of :func:`robust_policy_evaluation` (an exponential tilt of ``P``).

    Rows of terminal states are returned unchanged. Evaluating ``pi`` under this kernel with
    :func:`policy_evaluation` reproduces the robust values.

    Examples:
        >>> import numpy as np
        >>> from torchrl_tg.tabular import make_frozenlake, worst_case_kernel
        >>> lake = make_frozenlake("2x2", gamma=0.8)
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> q = worst_case_kernel(lake.P, lake.R, pi, 0.8, 0.05, lake.terminal)
        >>> np.round(q[0, 1], 3).tolist()  # more mass on the hole (state 1) than [0.2, 0.2, 0.6, 0]
        [0.216, 0.323, 0.461, 0.0]
    """
    return robust_policy_evaluation(
        P, R, pi, gamma, radius, terminal, maximize=maximize, return_kernel=True
    )[1]


def penalized_policy_evaluation(
    P: Any, R: Any, pi: Any, gamma: float, beta: float, terminal: Any = None, *,
    maximize: bool = False, tol: float = 1e-10, max_iter: int = 10_000, return_kernel: bool = False,
):
    """Action values of ``pi`` when the adversary pays ``beta * KL(q || p)`` at every step.

    Solves ``Q(s, a) = -beta log sum_s' p(s'|s,a) exp(-(R(s,a,s') + gamma V(s')) / beta)``, i.e.
    ``Q = min_q sum_s' q [R + gamma V] + beta KL(q || p)`` with minimiser ``q`` proportional to
    ``p exp(-(R + gamma V) / beta)``. With ``maximize=True`` the adversary instead maximises
    ``sum q [R + gamma V] - beta KL(q || p)`` (the thesis's "gradient ascent" variant).

    Args:
        P: nominal kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        gamma: discount in ``[0, 1]``.
        beta: KL weight ``> 0`` (large beta: weak adversary).
        terminal: terminal states.

    Keyword Args:
        maximize: optimistic (ascent) version.
        tol: sup-norm tolerance on the Bellman residual.
        max_iter: maximum number of outer iterations.
        return_kernel: also return the adversary's kernel.

    Returns:
        The penalised ``Q`` ``[S, A]`` (KL costs included), the array kind of ``P``.

    Examples:
        >>> from torchrl_tg.tabular import make_frozenlake, penalized_policy_evaluation
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> Q = penalized_policy_evaluation(lake.P, lake.R, pi, 1.0, 1e6, lake.terminal)
        >>> round(float(Q[0, 1]), 4)  # a prohibitive KL price leaves the nominal value
        0.6
    """
    Pt, Rt, pit, g, term = _prepare(P, R, pi, gamma, terminal)
    b = check_beta(beta)
    return _evaluate(P, Pt, Rt, pit, g, term, _penalized_backup(Pt, b, maximize), maximize=maximize, tol=tol,
                     max_iter=max_iter, return_kernel=return_kernel)


def penalized_adversary(
    P: Any, R: Any, pi: Any, gamma: float, beta: float, terminal: Any = None, *, maximize: bool = False
):
    """The optimal KL-penalised adversary's kernel, ``q`` proportional to ``p exp(-(R + gamma V)/beta)``.

    This is the minimiser of the thesis's Objective 2 for a fixed policy, i.e. the point that
    gradient descent with the transition gradient (:func:`transition_gradient`) converges to.

    Examples:
        >>> import numpy as np
        >>> from torchrl_tg.tabular import make_frozenlake, penalized_adversary
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> q = penalized_adversary(lake.P, lake.R, pi, 1.0, 2.0, lake.terminal)
        >>> np.round(q[0, 1], 3).tolist()  # the self-loop keeps its nominal 0.2 (see docs)
        [0.2, 0.299, 0.501, 0.0]
    """
    return penalized_policy_evaluation(
        P, R, pi, gamma, beta, terminal, maximize=maximize, return_kernel=True
    )[1]
