"""The transition gradient on tabular kernels: exact (Theorem 3) and sample-based (Theorem 4).

The adversary's kernel is a per-(s, a) softmax ``q(.|s, a) = softmax(logits[s, a, :])`` (use
``-inf`` logits for transitions the nominal kernel forbids, e.g. :func:`nominal_logits`). The
objective is

    J(logits) = E_{(s0, a0) ~ mu}[Q^beta_{pi, q}(s0, a0)],

where ``Q^beta`` is the value of ``pi`` under ``q`` when every step additionally costs
``beta * KL(q(.|s, a) || p(.|s, a))`` (``beta = 0``: the plain ``Q_{pi, q}``). Its minimiser over
unconstrained logits is the penalised adversary :func:`penalized_adversary`.

Exact gradient (Theorem 3, without the proportionality constant):
``dJ / dlogits[s, a, k] = eta(s, a) q(k|s, a) (g(k) - sum_j q(j|s, a) g(j))`` with
``g(k) = R(s, a, k) + beta log(q(k)/p(k)) + gamma V^beta(k)`` and ``eta`` the discounted
state-action occupancy from ``mu`` under ``(pi, q)`` (:func:`discounted_occupancy`).

Sample-based estimator (Theorem 4, Algorithm 1): episodes are drawn from the *nominal* kernel;
with ``rho_t = q(s_{t+1}|s_t, a_t) / p(s_{t+1}|s_t, a_t)``, ``W_{0:t} = prod_{i<=t} rho_i`` and
``u_t = r_t + beta log rho_t``,

    grad = mean over episodes of  sum_t grad log q(s_{t+1}|s_t, a_t) * G_t,
    G_t = sum_{t' >= t} gamma^{t'} W_{0:t'} u_{t'},

which is unbiased for the exact gradient (of the objective truncated at ``max_steps``). The prefix
product ``W_{0:t-1}`` inside ``G_t`` is the thesis's state-distribution ratio
``d^{pi, theta}(s) / d^pi(s)`` of eq. (3.8); Algorithm 1 as printed omits it (and counts ``rho_t``
twice), which biases the estimate; see ``docs/tabular.md``. The thesis's ``+1`` in the KL term
(``log(q/p) + 1``) has zero mean and is dropped here. :func:`transition_gradient` and
:func:`sample_transition_gradient` have runnable examples.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .robust_values import _evaluate_v, _q_from_v
from .validation import (
    as_tensor,
    check_gamma,
    check_initial_distribution,
    check_kernel,
    check_policy,
    check_reward,
    check_terminal,
    like,
)

__all__ = [
    "discounted_occupancy",
    "nominal_logits",
    "policy_gradient",
    "sample_episodes",
    "sample_policy_gradient",
    "sample_transition_gradient",
    "transition_gradient",
    "transition_objective",
]


def nominal_logits(P: Any):
    """Logits ``log P`` (``-inf`` where ``P = 0``) whose softmax is ``P``.

    Examples:
        >>> import numpy as np
        >>> nominal_logits(np.array([[[0.5, 0.5, 0.0]]] * 3)).tolist()[0][0][2]
        -inf
    """
    Pt = check_kernel(P)
    return like(P, torch.where(Pt > 0, Pt.log(), torch.full_like(Pt, float("-inf"))))


def _check_logits(logits: Any, S: int | None = None) -> torch.Tensor:
    t = as_tensor(logits, "logits", allow_neg_inf=True)
    if t.ndim != 3 or t.shape[0] != t.shape[2] or (S is not None and t.shape[0] != S):
        raise ValueError(f"logits: expected shape [S, A, S], got {list(t.shape)}")
    if bool((t == float("-inf")).all(-1).any()):
        raise ValueError("logits: a row is entirely -inf (no next state possible)")
    return t


def _kl_reward(q: torch.Tensor, nominal: torch.Tensor | None, beta: float) -> torch.Tensor:
    """``beta log(q / p)`` per transition (0 where ``q = 0``); raises if ``q`` is not << ``p``."""
    if beta == 0.0:
        return torch.zeros_like(q)
    if nominal is None:
        raise ValueError("nominal: the nominal kernel P is needed when beta > 0")
    if bool(((q > 0) & (nominal <= 0)).any()):
        raise ValueError("logits: q puts mass where the nominal kernel is 0 (infinite KL); use -inf logits there")
    ratio = torch.where(q > 0, q / torch.where(nominal > 0, nominal, 1.0), torch.ones_like(q))
    return beta * ratio.log()


def _setup(logits, R, pi, gamma, initial_distribution, beta, terminal, nominal):
    lt = _check_logits(logits)
    S, A, _ = lt.shape
    q = torch.softmax(lt, dim=-1)
    Rt = check_reward(R, S, A)
    pit = check_policy(pi, S, A)
    g = check_gamma(gamma)
    mu = check_initial_distribution(initial_distribution, S, A)
    term = check_terminal(terminal, S)
    b = float(beta)
    if not (b >= 0.0 and np.isfinite(b)):
        raise ValueError(f"beta: must be a finite number >= 0, got {beta}")
    nom = check_kernel(nominal, "nominal") if nominal is not None else None
    if nom is not None and nom.shape != lt.shape:
        raise ValueError(f"nominal: expected shape {list(lt.shape)}, got {list(nom.shape)}")
    Rb = Rt + _kl_reward(q, nom, b)
    return lt, q, Rb, pit, g, mu, term


def _occupancy(q, pi, gamma, mu, term):
    """eta(s, a) = sum_t gamma^t Pr(s_t = s, a_t = a) (0 at terminal states) and d(s)."""
    S, A, _ = q.shape
    keep = ~term
    mu_sa = mu[:, None] * pi if mu.ndim == 1 else mu
    mu_sa = torch.where(term[:, None], torch.zeros_like(mu_sa), mu_sa)
    inflow0 = torch.einsum("sa,sat->t", mu_sa, q)
    P_pi = torch.einsum("sa,sat->st", pi, q)
    nu = torch.zeros(S, dtype=q.dtype)
    k = int(keep.sum())
    if k:
        M = torch.eye(k, dtype=q.dtype) - gamma * P_pi[keep][:, keep].T
        nu[keep] = torch.linalg.solve(M, inflow0[keep])
    eta = mu_sa + gamma * pi * nu[:, None]
    eta = torch.where(term[:, None], torch.zeros_like(eta), eta)
    d = (mu if mu.ndim == 1 else torch.zeros(S, dtype=q.dtype)) + gamma * nu
    d = torch.where(term, torch.zeros_like(d), d)
    return eta, d


def discounted_occupancy(kernel: Any, pi: Any, gamma: float, initial_distribution: Any, terminal: Any = None):
    """Discounted state-action occupancy ``eta(s, a) = sum_t gamma^t Pr(s_t = s, a_t = a)``.

    Args:
        kernel: the kernel the agent moves under ``[S, A, S]``.
        pi: policy ``[S, A]``.
        gamma: discount.
        initial_distribution: over states ``[S]`` (``a0 ~ pi``) or state-action pairs ``[S, A]``.
        terminal: terminal states (their occupancy is 0).

    Examples:
        >>> import numpy as np
        >>> P = np.array([[[0.5, 0.5]], [[0.0, 1.0]]])
        >>> discounted_occupancy(P, np.ones((2, 1)), 1.0, np.array([1.0, 0.0]), [1]).tolist()
        [[2.0], [0.0]]
    """
    qt = check_kernel(kernel, "kernel")
    S, A, _ = qt.shape
    eta, _ = _occupancy(
        qt, check_policy(pi, S, A), check_gamma(gamma),
        check_initial_distribution(initial_distribution, S, A), check_terminal(terminal, S),
    )
    return like(kernel, eta)


def _objective(q, Rb, pi, gamma, mu, term):
    V = _evaluate_v(q, Rb, pi, gamma, term)
    Q = _q_from_v(q, Rb, V, gamma, term)
    J = (mu * V).sum() if mu.ndim == 1 else (mu * Q).sum()
    return J, Q, V


def transition_objective(
    logits: Any, R: Any, pi: Any, gamma: float, initial_distribution: Any, beta: float = 0.0,
    terminal: Any = None, *, nominal: Any = None,
):
    """``J = E_mu[Q^beta_{pi, softmax(logits)}(s0, a0)]`` (KL cost ``beta`` per step).

    Args:
        logits: adversary logits ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        gamma: discount.
        initial_distribution: ``[S]`` (``a0 ~ pi``) or ``[S, A]``.
        beta: KL weight ``>= 0``.
        terminal: terminal states.

    Keyword Args:
        nominal: nominal kernel ``P`` (needed when ``beta > 0``).

    Returns:
        A 0-d array/tensor (the kind of ``logits``).

    Examples:
        >>> from torchrl_tg.tabular import make_frozenlake, nominal_logits, transition_objective
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> round(float(transition_objective(nominal_logits(lake.P), lake.R, pi, 1.0,
        ...                                  lake.initial_distribution, terminal=lake.terminal)), 6)
        0.6
    """
    _, q, Rb, pit, g, mu, term = _setup(logits, R, pi, gamma, initial_distribution, beta, terminal, nominal)
    J, _, _ = _objective(q, Rb, pit, g, mu, term)
    return like(logits, J)


def transition_gradient(
    logits: Any, R: Any, pi: Any, gamma: float, initial_distribution: Any, beta: float = 0.0,
    terminal: Any = None, *, nominal: Any = None,
):
    """Exact gradient of :func:`transition_objective` with respect to the logits (Theorem 3).

    Returns:
        The gradient ``[S, A, S]`` (zero where ``q = 0`` and at terminal states), the kind of
        ``logits``.

    Examples:
        >>> import numpy as np
        >>> from torchrl_tg.tabular import make_frozenlake, nominal_logits, transition_gradient
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> grad = transition_gradient(nominal_logits(lake.P), lake.R, pi, 1.0,
        ...     lake.initial_distribution, beta=0.5, terminal=lake.terminal, nominal=lake.P)
        >>> bool(np.allclose(grad.sum(-1), 0.0))  # softmax gradients sum to zero per row
        True
    """
    _, q, Rb, pit, g, mu, term = _setup(logits, R, pi, gamma, initial_distribution, beta, terminal, nominal)
    _, _, V = _objective(q, Rb, pit, g, mu, term)
    eta, _ = _occupancy(q, pit, g, mu, term)
    G = Rb + g * V[None, None, :]
    G = torch.where(q > 0, G, torch.zeros_like(G))
    grad = eta[..., None] * q * (G - (q * G).sum(-1, keepdim=True))
    return like(logits, grad)


def policy_gradient(
    policy_logits: Any, kernel_logits: Any, R: Any, gamma: float, initial_distribution: Any,
    beta: float = 0.0, terminal: Any = None, *, nominal: Any = None,
):
    """Exact gradient of ``J`` with respect to softmax policy logits ``[S, A]`` (Proposition 2).

    ``J = E_mu[Q^beta_{pi, q}]`` with ``pi = softmax(policy_logits)`` and ``q = softmax(kernel_logits)``.

    Examples:
        >>> import numpy as np
        >>> from torchrl_tg.tabular import make_frozenlake, nominal_logits, policy_gradient
        >>> lake = make_frozenlake("2x2")
        >>> g = policy_gradient(np.zeros((4, 4)), nominal_logits(lake.P), lake.R, 0.8,
        ...                     lake.initial_distribution, terminal=lake.terminal)
        >>> int(np.argmax(g[0]))  # from the uniform policy, "down" improves fastest at state 0
        1
    """
    pl = as_tensor(policy_logits, "policy_logits", allow_neg_inf=True)
    if pl.ndim != 2:
        raise ValueError(f"policy_logits: expected shape [S, A], got {list(pl.shape)}")
    pi = torch.softmax(pl, dim=-1)
    _, q, Rb, pit, g, mu, term = _setup(kernel_logits, R, pi, gamma, initial_distribution, beta, terminal, nominal)
    _, Q, V = _objective(q, Rb, pit, g, mu, term)
    _, d = _occupancy(q, pit, g, mu, term)
    grad = d[:, None] * pit * (Q - V[:, None])
    return like(policy_logits, grad)


def sample_episodes(
    P: Any, R: Any, pi: Any, initial_distribution: Any, *, num_episodes: int, max_steps: int,
    terminal: Any = None, generator: torch.Generator | None = None,
) -> dict[str, Any]:
    """Draws episodes from the nominal kernel ``P`` under ``pi`` (vectorised over episodes).

    Args:
        P: nominal kernel ``[S, A, S]``.
        R: reward ``[S, A, S]`` or ``[S, A]``.
        pi: policy ``[S, A]``.
        initial_distribution: ``[S]`` (``a0 ~ pi``) or ``[S, A]``.

    Keyword Args:
        num_episodes: number of episodes ``N``.
        max_steps: truncation ``T`` (episodes also end on entering a terminal state).
        terminal: terminal states.
        generator: a seeded ``torch.Generator`` for reproducibility.

    Returns:
        A dict with ``states``, ``actions``, ``next_states`` (integers ``[N, T]``), ``rewards``
        ``[N, T]``, ``valid`` (boolean ``[N, T]``: the step happened) and ``joint_start`` (whether
        ``a0`` came from ``initial_distribution`` rather than ``pi``); numpy or torch like ``P``.

    Examples:
        >>> import torch
        >>> from torchrl_tg.tabular import make_frozenlake, sample_episodes
        >>> lake = make_frozenlake("2x2")
        >>> ep = sample_episodes(lake.P, lake.R, lake.deterministic_policy({0: 1, 2: 2}),
        ...     lake.initial_distribution, num_episodes=3, max_steps=5, terminal=lake.terminal,
        ...     generator=torch.Generator().manual_seed(0))
        >>> ep["states"].shape
        (3, 5)
    """
    Pt = check_kernel(P)
    S, A, _ = Pt.shape
    Rt = check_reward(R, S, A)
    pit = check_policy(pi, S, A)
    mu = check_initial_distribution(initial_distribution, S, A)
    term = check_terminal(terminal, S)
    N, T = int(num_episodes), int(max_steps)
    if N < 1 or T < 1:
        raise ValueError(f"num_episodes and max_steps must be >= 1, got {N} and {T}")
    Pc, pic = Pt.cpu(), pit.cpu()
    if mu.ndim == 1:
        s = torch.multinomial(mu.cpu().expand(N, S), 1, replacement=True, generator=generator).squeeze(-1)
        a = torch.multinomial(pic[s], 1, generator=generator).squeeze(-1)
    else:
        sa = torch.multinomial(mu.cpu().reshape(1, -1).expand(N, S * A), 1, generator=generator).squeeze(-1)
        s, a = sa // A, sa % A
    alive = ~term[s]
    out = {k: torch.zeros(N, T, dtype=torch.long) for k in ("states", "actions", "next_states")}
    out["rewards"] = torch.zeros(N, T, dtype=torch.float64)
    out["valid"] = torch.zeros(N, T, dtype=torch.bool)
    for t in range(T):
        if not bool(alive.any()):
            break
        s_next = torch.multinomial(Pc[s, a], 1, generator=generator).squeeze(-1)
        out["states"][:, t], out["actions"][:, t], out["next_states"][:, t] = s, a, s_next
        out["rewards"][:, t] = torch.where(alive, Rt[s, a, s_next], 0.0)
        out["valid"][:, t] = alive
        alive = alive & ~term[s_next]
        s = s_next
        a = torch.multinomial(pic[s], 1, generator=generator).squeeze(-1)
    if isinstance(P, torch.Tensor):
        res: dict[str, Any] = {k: v.to(P.device) for k, v in out.items()}
    else:
        res = {k: v.numpy() for k, v in out.items()}
    res["joint_start"] = mu.ndim == 2
    return res


def _episode_tensors(episodes: dict[str, Any]):
    try:
        ep = {k: torch.as_tensor(episodes[k]) for k in ("states", "actions", "next_states", "rewards", "valid")}
    except KeyError as err:
        raise ValueError(f"episodes: missing key {err}") from err
    shapes = {tuple(v.shape) for v in ep.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"episodes: all entries must share one shape [N, T], got {sorted(shapes)}")
    ep["rewards"] = ep["rewards"].to(torch.float64)
    ep["valid"] = ep["valid"].to(torch.bool)
    return ep


def _weighted_returns(q, P, ep, gamma, beta):
    """``G_t = sum_{t' >= t} gamma^t' W_{0:t'} u_t'`` for every step of every episode."""
    s, a, s2, valid = ep["states"], ep["actions"], ep["next_states"], ep["valid"]
    p_nom = P[s, a, s2]
    if bool((valid & (p_nom <= 0)).any()):
        raise ValueError("episodes: contain a transition the nominal kernel P gives probability 0")
    q_step = q[s, a, s2]
    log_rho = torch.where(valid, q_step.clamp_min(1e-300).log() - p_nom.clamp_min(1e-300).log(), 0.0)
    log_w = torch.cumsum(log_rho, dim=1)
    T = s.shape[1]
    disc = torch.tensor(gamma, dtype=torch.float64) ** torch.arange(T, dtype=torch.float64)
    u = ep["rewards"] + beta * log_rho
    contrib = torch.where(valid & (q_step > 0), disc * log_w.exp() * u, 0.0)
    G = torch.flip(torch.cumsum(torch.flip(contrib, [1]), 1), [1])
    return G


def sample_transition_gradient(
    logits: Any, P: Any, episodes: dict[str, Any], gamma: float, beta: float = 0.0, *,
    return_per_episode: bool = False,
):
    """Sample-based transition gradient from nominal episodes (Theorem 4, Algorithm 1).

    Its mean over episodes is the exact :func:`transition_gradient` of the objective truncated
    at the episodes' ``max_steps`` (the initial distribution is the one the episodes were drawn
    from; the rewards are those recorded in the episodes).

    Args:
        logits: adversary logits ``[S, A, S]``.
        P: the nominal kernel the episodes were drawn from.
        episodes: output of :func:`sample_episodes`.
        gamma: discount.
        beta: KL weight ``>= 0``.

    Keyword Args:
        return_per_episode: also return each episode's estimate ``[N, S, A, S]``.

    Returns:
        The mean estimate ``[S, A, S]`` (and the per-episode estimates), the kind of ``logits``.

    Examples:
        >>> import numpy as np, torch
        >>> from torchrl_tg.tabular import (make_frozenlake, nominal_logits, sample_episodes,
        ...     sample_transition_gradient)
        >>> lake = make_frozenlake("2x2")
        >>> pi = lake.deterministic_policy({0: 1, 2: 2})
        >>> ep = sample_episodes(lake.P, lake.R, pi, lake.initial_distribution, num_episodes=4000,
        ...     max_steps=60, terminal=lake.terminal, generator=torch.Generator().manual_seed(0))
        >>> grad = sample_transition_gradient(nominal_logits(lake.P), lake.P, ep, 1.0)
        >>> np.round(grad[0, 1], 1).tolist()  # exact: [0, -0.277, 0.277, 0]
        [0.0, -0.3, 0.3, 0.0]
    """
    lt = _check_logits(logits)
    Pt = check_kernel(P)
    if Pt.shape != lt.shape:
        raise ValueError(f"P: expected shape {list(lt.shape)}, got {list(Pt.shape)}")
    g = check_gamma(gamma)
    b = float(beta)
    if not (b >= 0.0 and np.isfinite(b)):
        raise ValueError(f"beta: must be a finite number >= 0, got {beta}")
    ep = _episode_tensors(episodes)
    lt, Pt = lt.cpu(), Pt.cpu()
    S, A, _ = lt.shape
    q = torch.softmax(lt, dim=-1)
    G = _weighted_returns(q, Pt, ep, g, b)
    s, a, s2, valid = ep["states"], ep["actions"], ep["next_states"], ep["valid"]
    N, T = s.shape
    score = torch.nn.functional.one_hot(s2, S).to(torch.float64) - q[s, a]  # [N, T, S]
    vals = (torch.where(valid, G, 0.0)[..., None] * score).reshape(N * T, S)
    rows = (s * A + a).reshape(-1)
    if return_per_episode:
        idx = torch.arange(N).repeat_interleave(T) * (S * A) + rows
        per = torch.zeros(N * S * A, S, dtype=torch.float64).index_add_(0, idx, vals).reshape(N, S, A, S)
        return like(logits, per.mean(0)), like(logits, per)
    total = torch.zeros(S * A, S, dtype=torch.float64).index_add_(0, rows, vals)
    return like(logits, (total / N).reshape(S, A, S))


def sample_policy_gradient(
    policy_logits: Any, kernel_logits: Any, P: Any, episodes: dict[str, Any], gamma: float,
    beta: float = 0.0, *, return_per_episode: bool = False,
):
    """Sample-based policy gradient under the adversary's kernel from nominal episodes (eq. 3.10).

    The episodes must have been drawn with ``pi = softmax(policy_logits)`` from ``P``; transition
    adjustment ratios re-weight them to the adversary's kernel ``softmax(kernel_logits)``.

    Returns:
        The mean estimate ``[S, A]`` (and per-episode estimates ``[N, S, A]``).

    Examples:
        >>> import numpy as np, torch
        >>> from torchrl_tg.tabular import (make_frozenlake, nominal_logits, sample_episodes,
        ...     sample_policy_gradient)
        >>> lake = make_frozenlake("2x2")
        >>> ep = sample_episodes(lake.P, lake.R, np.full((4, 4), 0.25), lake.initial_distribution,
        ...     num_episodes=2000, max_steps=40, terminal=lake.terminal,
        ...     generator=torch.Generator().manual_seed(0))
        >>> g = sample_policy_gradient(np.zeros((4, 4)), nominal_logits(lake.P), lake.P, ep, 0.8)
        >>> int(np.argmax(g[0]))
        1
    """
    pl = as_tensor(policy_logits, "policy_logits", allow_neg_inf=True).cpu()
    lt = _check_logits(kernel_logits).cpu()
    Pt = check_kernel(P).cpu()
    S, A, _ = lt.shape
    if tuple(pl.shape) != (S, A) or Pt.shape != lt.shape:
        raise ValueError("policy_logits, kernel_logits and P: shapes [S, A], [S, A, S], [S, A, S] expected")
    g = check_gamma(gamma)
    ep = _episode_tensors(episodes)
    pi = torch.softmax(pl, dim=-1)
    q = torch.softmax(lt, dim=-1)
    G = _weighted_returns(q, Pt, ep, g, float(beta))
    s, a, valid = ep["states"], ep["actions"], ep["valid"]
    N, T = s.shape
    use = valid.clone()
    if episodes.get("joint_start", False):
        use[:, 0] = False
    score = torch.nn.functional.one_hot(a, A).to(torch.float64) - pi[s]  # [N, T, A]
    vals = (torch.where(use, G, 0.0)[..., None] * score).reshape(N * T, A)
    rows = s.reshape(-1)
    if return_per_episode:
        idx = torch.arange(N).repeat_interleave(T) * S + rows
        per = torch.zeros(N * S, A, dtype=torch.float64).index_add_(0, idx, vals).reshape(N, S, A)
        return like(policy_logits, per.mean(0)), like(policy_logits, per)
    total = torch.zeros(S, A, dtype=torch.float64).index_add_(0, rows, vals)
    return like(policy_logits, total / N)
