"""Robust policy iteration: the max-min optimal deterministic policy (Proposition 1).

For (s, a)-rectangular uncertainty sets a deterministic Markov policy is max-min optimal
(Iyengar 2005; Proposition 1 of the thesis). Robust policy iteration alternates an exact robust
evaluation (:func:`robust_policy_evaluation` or :func:`penalized_policy_evaluation`) with a greedy
improvement on the robust ``Q``, and stops when the greedy policy no longer changes.

Examples:
    >>> from torchrl_tg.tabular import make_frozenlake, robust_policy_iteration
    >>> lake = make_frozenlake("2x2")
    >>> pi, Q = robust_policy_iteration(lake.P, lake.R, 0.8, radius=0.1, terminal=lake.terminal)
    >>> int(pi[0].argmax())  # a radius-0.1 adversary makes "left" optimal at state 0
    0
"""

from __future__ import annotations

from typing import Any

import torch

from .robust_values import _penalized_backup, _prepare, _robust_backup, _solve_fixed_point
from .validation import check_beta, check_radius, like

__all__ = ["robust_policy_iteration"]


def robust_policy_iteration(
    P: Any,
    R: Any,
    gamma: float,
    radius: Any = None,
    beta: float | None = None,
    terminal: Any = None,
    *,
    tie_tol: float = 1e-9,
    max_iter: int = 1000,
):
    """Max-min optimal deterministic policy for a KL ball (``radius``) or a KL penalty (``beta``).

    Args:
        P: nominal kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        gamma: discount in ``[0, 1]``.
        radius: KL radius of the (s, a)-rectangular ball (``0``: nominal MDP).
        beta: KL penalty weight (the adversary pays ``beta * KL`` per step). Give exactly one of
            ``radius`` and ``beta``.
        terminal: terminal states.

    Keyword Args:
        tie_tol: an action replaces the current one only if it is better by more than this.
        max_iter: maximum number of improvement steps.

    Returns:
        ``(pi, Q)``: a one-hot policy ``[S, A]`` and its robust ``Q`` ``[S, A]``, the kind of ``P``.

    Examples:
        >>> from torchrl_tg.tabular import make_frozenlake, robust_policy_iteration
        >>> lake = make_frozenlake("2x2")
        >>> pi, Q = robust_policy_iteration(lake.P, lake.R, 1.0, radius=0.0, terminal=lake.terminal)
        >>> int(pi[0].argmax()), round(float(Q[0].max()), 6)  # gamma = 1: "left" reaches G surely
        (0, 1.0)
    """
    if (radius is None) == (beta is None):
        raise ValueError("robust_policy_iteration: give exactly one of radius and beta")
    Pt, Rt, _, g, term = _prepare(P, R, None, gamma, terminal)
    S, A, _ = Pt.shape
    if radius is not None:
        rt = check_radius(radius).to(Pt.device)
        backup = _robust_backup(Pt, rt, False)
    else:
        backup = _penalized_backup(Pt, check_beta(beta), False)
    # start from the nominal greedy policy of a few sweeps of nominal value iteration
    V = torch.zeros(S, dtype=Pt.dtype, device=Pt.device)
    for _ in range(50):
        Qn = (Pt * (Rt + g * V[None, None, :])).sum(-1)
        V = torch.where(term, torch.zeros_like(V), Qn.max(-1).values)
    actions = Qn.argmax(-1)
    fell_back = False
    for _ in range(max_iter):
        pi = torch.nn.functional.one_hot(actions, A).to(Pt.dtype)
        try:
            Q, _ = _solve_fixed_point(Pt, Rt, pi, g, term, backup, maximize=False, tol=1e-11, max_iter=10_000)
        except ValueError:
            if fell_back:
                raise
            # with gamma = 1 the greedy start may not terminate: restart from the uniform policy
            fell_back = True
            uniform = torch.full((S, A), 1.0 / A, dtype=Pt.dtype, device=Pt.device)
            Q, _ = _solve_fixed_point(Pt, Rt, uniform, g, term, backup, maximize=False, tol=1e-11, max_iter=10_000)
            actions = Q.argmax(-1)
            continue
        best = Q.max(-1)
        current = Q.gather(-1, actions[:, None]).squeeze(-1)
        improve = (best.values > current + tie_tol) & ~term
        if not bool(improve.any()):
            return like(P, pi), like(P, Q)
        actions = torch.where(improve, best.indices, actions)
    raise RuntimeError(f"robust_policy_iteration did not converge in {max_iter} iterations")
