"""Ratio-weighted advantage estimation: GAE under a perturbed transition kernel.

Functional (pure tensor) building blocks of the transition-gradient losses, following the layout of
``torchrl.objectives.value.functional``: every tensor is ``[*B, T, F]`` with time at ``time_dim``
(default ``-2``), and every vectorised estimator has a Python-loop reference it is tested against.

Setting (thesis ch. 3, Theorem 4 "transition adjustment sampling"): the data were collected with the
policy pi and the *nominal* kernel p, and we want quantities under the *perturbed* kernel
p~_theta. The policy is the same under both, so the likelihood ratio of a trajectory prefix is the
product of per-step transition ratios

.. math::

    \\rho_t = \\frac{\\tilde p_\\theta(s_{t+1} \\mid s_t, a_t)}{p(s_{t+1} \\mid s_t, a_t)},
    \\qquad W_{t,t'} = \\prod_{i=t}^{t'} \\rho_i \\quad \\text{(Eq. 3.11)}.

**Estimator.** With the TD error ``delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)``
the ratio-weighted GAE is

.. math::

    A_t = \\sum_{t' \\ge t} (\\gamma\\lambda)^{t'-t} W_{t,t'} \\, \\delta_{t'}
    \\quad\\Longleftrightarrow\\quad
    A_t = \\rho_t \\big(\\delta_t + \\gamma\\lambda (1 - d_t) A_{t+1}\\big),

with the trace cut at episode boundaries (``d_t = done_t``) and no bootstrapping through
``terminated`` (exactly like TorchRL's GAE, which it reproduces when every ``rho_t = 1``).

**Done steps are masked here.** On a step with ``done_t`` set, ``rho_t = 1``: the estimators
replace ``log_ratio`` by 0 there themselves, whatever the caller passes. This is the package's
contract (``docs/CONTRACTS.md``): :class:`~torchrl_tg.envs.NoisyVelocity` applies no noise on a
done step (nothing is simulated from it), so no ratio belongs to it.
``rho_t`` itself multiplies ``delta_t`` because ``delta_t`` depends on ``s_{t+1} ~ p(.|s_t, a_t)``:
``E_p[rho_t f(s_{t+1}) | s_t, a_t] = E_{p~}[f(s_{t+1}) | s_t, a_t]``. By the tower rule, for
untruncated ratios,

.. math::

    \\mathbb E_p[W_{t,t+k}\\,\\delta_{t+k} \\mid s_t, a_t]
    = \\mathbb E_{\\tilde p}[\\delta_{t+k} \\mid s_t, a_t],

so ``E_p[A_t | s_t, a_t]`` equals the expectation of ordinary GAE computed on data drawn from
``p~``: for ``lambda = 1`` (and episodes that end inside the batch) it is
``Q_{pi,p~}(s_t, a_t) - V(s_t)`` for *any* critic V, because ``E_p[rho] = 1`` makes the
``V``-terms telescope in expectation. The value target is ``A_t + V(s_t)``.

**Transition advantage.** ``psi_t = delta_t + gamma lambda (1 - d_t) A_{t+1}`` is the quantity inside
the recursion (so ``A_t = rho_t psi_t``): a lambda-return target for the transition
``(s_t, a_t) -> s_{t+1}`` under p~ minus the baseline ``V(s_t)``. It is what the adversary's
score-function term is weighted by (see :func:`transition_gradient_surrogate`).

**State-distribution correction** (Eq. 3.8-3.10). ``d^{pi,p~}(s_t) / d^{pi,p}(s_t)`` is estimated by
the ratio of the prefix that led to ``s_t``: ``w_t = prod_{i=start(t)}^{t-1} rho_i`` (``w = 1`` at the
first step of an episode, i.e. at the first step of the batch or right after a ``done``), truncated
above at ``state_ratio_clip``. If a batch starts mid-episode the correction is relative to the
state distribution at the batch start. The untruncated ``E_p[w_t] = 1``; the default cap of 2 keeps
every weight in ``[0, 2]`` (at most twice its nominal importance, variance <= 1) at the price of a
downward bias on states that p~ makes much more likely.

**Truncation.** ``ratio_clip`` replaces every ``rho_t`` in the advantage by ``min(rho_t, ratio_clip)``
(V-trace's rho-bar with c-bar = rho-bar). The default ``None`` keeps the estimator unbiased, which is
what the transition gradient needs (the gradient check against the exact tabular gradient uses it);
the effective horizon is ``1 / (1 - gamma lambda)`` (about 17 steps for 0.99 / 0.95), so for a
KL-regularised adversary with per-step chi-square divergence ``c`` the variance of the trace grows
like ``(1 + c)^17``, mild for ``c << 0.1``. Set ``ratio_clip`` (e.g. 2-10) when the adversary is
far from the nominal kernel.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

__all__ = [
    "RatioWeightedGAEOutput",
    "ratio_weighted_gae",
    "ratio_weighted_gae_terms",
    "ratio_weighted_gae_loop",
    "ratio_weighted_return",
    "transition_gradient_surrogate",
    "effective_sample_size",
]

SHAPE_ERR = "state_value, next_state_value, reward, done, terminated and log_ratio must share one shape [*B, T, F], got {}."


class RatioWeightedGAEOutput(NamedTuple):
    """All outputs of :func:`ratio_weighted_gae_terms`, each ``[*B, T, F]``.

    Attributes:
        advantage: ratio-weighted GAE ``A_t``.
        value_target: ``A_t + V(s_t)``, the critic's regression target under p~.
        transition_advantage: ``psi_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``; ``A_t = rho_t psi_t``.
        state_weight: truncated ``prod_{i=start}^{t-1} rho_i`` (ones when the correction is off).
        log_cumulative_ratio: untruncated ``sum_{i=start}^{t} log rho_i`` (prefix through step t),
            for diagnostics (effective sample size).
    """

    advantage: torch.Tensor
    value_target: torch.Tensor
    transition_advantage: torch.Tensor
    state_weight: torch.Tensor
    log_cumulative_ratio: torch.Tensor


def _reverse_linear_scan(coef: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Solves ``y_t = x_t + coef_t * y_{t+1}`` (``y_T = 0``) along dim -2 in ``ceil(log2 T)`` steps.

    Hillis-Steele doubling on the affine maps ``y -> x + coef * y``: after the step with shift k,
    ``x_t`` holds the sum of the next 2k terms and ``coef_t`` the product of the next 2k
    coefficients. Only products and sums, no division, so it is as stable as the sequential loop.
    """
    T = x.shape[-2]
    k = 1
    while k < T:
        pad = x.new_zeros((*x.shape[:-2], k, x.shape[-1]))
        x_next = torch.cat([x[..., k:, :], pad], dim=-2)
        coef_next = torch.cat([coef[..., k:, :], pad], dim=-2)
        x = x + coef * x_next
        coef = coef * coef_next
        k *= 2
    return x


def _shift_left(x: torch.Tensor) -> torch.Tensor:
    """``out_t = x_{t+1}``, zero at the last step (dim -2)."""
    return torch.cat([x[..., 1:, :], torch.zeros_like(x[..., :1, :])], dim=-2)


_TENSOR_ARGS = ("state_value", "next_state_value", "reward", "done", "terminated", "log_ratio")


def _legacy_positional(owner: str, extra: tuple, terminated, log_ratio):
    """``(terminated, log_ratio)`` from the keywords, or from the 8-positional form of earlier versions.

    ``terminated`` and ``log_ratio`` are keyword arguments. The full positional form
    ``(gamma, lmbda, v, nv, r, done, terminated, log_ratio)`` of earlier versions is unambiguous and
    still accepted; seven positional arguments are refused: the seventh could be either, and a
    log-ratio read as ``terminated`` gives finite, silently wrong advantages.
    """
    if not extra:
        return terminated, log_ratio
    if len(extra) == 2 and terminated is None and log_ratio is None:
        return extra
    if len(extra) == 1:
        raise ValueError(
            f"{owner}: a 7th positional argument is ambiguous (terminated or log_ratio?); pass "
            "terminated= and log_ratio= by keyword."
        )
    if len(extra) == 2:
        raise TypeError(f"{owner}: terminated/log_ratio given both by position and by keyword.")
    raise TypeError(
        f"{owner} takes at most 8 positional arguments (gamma, lmbda, state_value, "
        f"next_state_value, reward, done, terminated, log_ratio), got {6 + len(extra)}."
    )


def _check_unit_interval(name: str, x) -> None:
    """``0 <= x <= 1`` for a discount or a GAE lambda (a float or a tensor of them; NaN fails)."""
    if torch.is_tensor(x):
        ok = bool(((x >= 0) & (x <= 1)).all())
        shown = x if x.numel() == 1 else f"a tensor with values in [{float(x.min())}, {float(x.max())}]"
    else:
        ok = 0 <= x <= 1
        shown = x
    if not ok:
        raise ValueError(f"{name} must be in [0, 1], got {shown}.")


def _check_flag(name: str, x: torch.Tensor) -> None:
    """``done``/``terminated`` hold booleans (bool dtype, or numbers that are all 0 or 1)."""
    if x.dtype == torch.bool or bool(((x == 0) | (x == 1)).all()):
        return
    hint = " (a log-ratio passed as terminated? pass log_ratio= by keyword)" if name == "terminated" else ""
    raise ValueError(
        f"{name} must be boolean (or 0/1 numbers), got {x.dtype} values other than 0 and 1{hint}."
    )


def _check(gamma, lmbda, tensors, *, time_dim, ratio_clip, state_ratio_clip) -> None:
    """Every argument of the estimator checked before any maths, each error naming its argument."""
    _check_unit_interval("gamma", gamma)
    _check_unit_interval("lmbda", lmbda)
    for name, clip in (("ratio_clip", ratio_clip), ("state_ratio_clip", state_ratio_clip)):
        if clip is not None and not clip > 0:
            raise ValueError(f"{name} must be > 0 or None, got {clip}.")
    shapes = {name: tuple(t.shape) for name, t in zip(_TENSOR_ARGS, tensors)}
    if len(set(shapes.values())) != 1:
        raise ValueError(SHAPE_ERR.format(", ".join(f"{k}={list(v)}" for k, v in shapes.items())))
    shape = shapes["state_value"]
    if len(shape) < 2:
        raise ValueError(
            f"state_value and the other tensors must be [*B, T, F] (at least 2 dims), got {list(shape)}."
        )
    if not -len(shape) <= time_dim < len(shape):
        raise ValueError(f"time_dim={time_dim} is out of range for tensors of shape {list(shape)}.")
    if len(shape) == 2:
        t_dim = time_dim % 2
        if shape[1 - t_dim] != 1:
            raise ValueError(
                f"state_value has shape {list(shape)} with time at time_dim={time_dim}, read as "
                f"[T={shape[t_dim]}, F={shape[1 - t_dim]}]: a [B, T] tensor without its trailing "
                "feature dim is read with its batch as time. Add the feature dim (x.unsqueeze(-1), "
                "shape [B, T, 1]); a true [T, F] input with F > 1 takes a leading batch dim ([1, T, F])."
            )
    _check_flag("done", tensors[3])
    _check_flag("terminated", tensors[4])


def _prefix_log_ratio(log_ratio: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
    """``L_t = sum_{i=start(t)}^{t-1} log rho_i`` with ``L = 0`` at the batch start and after a done."""
    # forward recursion L_t = (1 - d_{t-1}) (L_{t-1} + log rho_{t-1}); flip time to reuse the scan.
    not_done = (~done).to(log_ratio.dtype)
    x = not_done * log_ratio  # x_{t-1} feeds L_t
    shifted_x = torch.cat([torch.zeros_like(x[..., :1, :]), x[..., :-1, :]], dim=-2)
    shifted_c = torch.cat([torch.zeros_like(not_done[..., :1, :]), not_done[..., :-1, :]], dim=-2)
    # L_t = shifted_x_t + shifted_c_t * L_{t-1}
    flip = lambda t: t.flip(-2)  # noqa: E731
    return flip(_reverse_linear_scan(flip(shifted_c), flip(shifted_x)))


def ratio_weighted_gae_terms(
    gamma: float | torch.Tensor,
    lmbda: float | torch.Tensor,
    state_value: torch.Tensor,
    next_state_value: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    *legacy: torch.Tensor,
    terminated: torch.Tensor | None = None,
    log_ratio: torch.Tensor | None = None,
    ratio_clip: float | None = None,
    state_correction: bool = False,
    state_ratio_clip: float | None = 2.0,
    time_dim: int = -2,
) -> RatioWeightedGAEOutput:
    """Ratio-weighted GAE with every intermediate term (vectorised, ``O(T log T)``).

    See the module docstring for the estimator and its derivation. Arguments as in
    :func:`ratio_weighted_gae`.

    Returns:
        RatioWeightedGAEOutput: advantage, value_target, transition_advantage, state_weight and
        log_cumulative_ratio, each shaped like ``state_value``.

    Examples:
        >>> import torch
        >>> T = 4
        >>> v, nv, r = torch.zeros(T, 1), torch.zeros(T, 1), torch.ones(T, 1)
        >>> done = torch.zeros(T, 1, dtype=torch.bool)
        >>> out = ratio_weighted_gae_terms(0.5, 1.0, v, nv, r, done, log_ratio=torch.zeros(T, 1))
        >>> out.advantage.squeeze(-1)
        tensor([1.8750, 1.7500, 1.5000, 1.0000])
        >>> torch.equal(out.advantage, out.transition_advantage)  # rho = 1
        True
    """
    terminated, log_ratio = _legacy_positional("ratio_weighted_gae_terms", legacy, terminated, log_ratio)
    if terminated is None:
        terminated = done
    if log_ratio is None:
        log_ratio = torch.zeros_like(reward)
    tensors = (state_value, next_state_value, reward, done, terminated, log_ratio)
    _check(gamma, lmbda, tensors, time_dim=time_dim, ratio_clip=ratio_clip,
           state_ratio_clip=state_ratio_clip)
    if time_dim != -2 and time_dim != state_value.ndim - 2:
        return _terms_time_moved(gamma, lmbda, tensors, time_dim=time_dim, ratio_clip=ratio_clip,
                                 state_correction=state_correction, state_ratio_clip=state_ratio_clip)
    return _terms(gamma, lmbda, *tensors, ratio_clip=ratio_clip, state_correction=state_correction,
                  state_ratio_clip=state_ratio_clip)


def _terms_time_moved(gamma, lmbda, tensors, *, time_dim, **kwargs) -> RatioWeightedGAEOutput:
    out = _terms(gamma, lmbda, *(t.movedim(time_dim, -2) for t in tensors), **kwargs)
    return RatioWeightedGAEOutput(*(t.movedim(-2, time_dim) for t in out))


def _terms(gamma, lmbda, state_value, next_state_value, reward, done, terminated, log_ratio, *,
           ratio_clip, state_correction, state_ratio_clip) -> RatioWeightedGAEOutput:
    """The estimator on checked tensors with time at dim -2."""
    done = done.bool()
    terminated = terminated.bool()
    dtype = state_value.dtype
    # done steps carry no noise (docs/CONTRACTS.md): their ratio is 1, whatever was passed
    log_ratio = log_ratio.to(dtype).masked_fill(done, 0.0)
    not_done = (~done).to(dtype)
    not_terminated = (~terminated).to(dtype)

    rho = log_ratio.exp()
    if ratio_clip is not None:
        rho = rho.clamp_max(ratio_clip)
    delta = reward + gamma * not_terminated * next_state_value - state_value
    gl = gamma * lmbda
    advantage = _reverse_linear_scan(rho * gl * not_done, rho * delta)
    transition_advantage = delta + gl * not_done * _shift_left(advantage)
    value_target = advantage + state_value

    prefix = _prefix_log_ratio(log_ratio, done)
    if state_correction:
        log_w = prefix if state_ratio_clip is None else prefix.clamp_max(math.log(state_ratio_clip))
        state_weight = log_w.exp()
    else:
        state_weight = torch.ones_like(state_value)
    return RatioWeightedGAEOutput(
        advantage, value_target, transition_advantage, state_weight, prefix + log_ratio
    )


def ratio_weighted_gae(
    gamma: float | torch.Tensor,
    lmbda: float | torch.Tensor,
    state_value: torch.Tensor,
    next_state_value: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    *legacy: torch.Tensor,
    terminated: torch.Tensor | None = None,
    log_ratio: torch.Tensor | None = None,
    ratio_clip: float | None = None,
    state_correction: bool = False,
    state_ratio_clip: float | None = 2.0,
    time_dim: int = -2,
) -> tuple[torch.Tensor, ...]:
    """GAE under the perturbed kernel by transition adjustment sampling (thesis Eq. 3.11, Thm. 4).

    ``A_t = rho_t (delta_t + gamma lambda (1 - done_t) A_{t+1})`` with
    ``rho_t = exp(log_ratio_t)`` (optionally truncated at ``ratio_clip``), i.e. each TD error is
    weighted by the cumulative product of transition ratios from t on. With all ratios equal to 1
    this is :func:`torchrl.objectives.value.functional.generalized_advantage_estimate`.

    Args:
        gamma (scalar): discount factor.
        lmbda (scalar): GAE lambda.
        state_value (Tensor): ``V(s_t)``.
        next_state_value (Tensor): ``V(s_{t+1})``.
        reward (Tensor): ``r_t``.
        done (Tensor): end of a trajectory (terminated or truncated), boolean: the trace and the
            state correction restart after it, and the step's ratio is taken as 1 (``log_ratio``
            is masked to 0 there *by this function*: no noise is applied on a done step).

    Keyword Args:
        terminated (Tensor, optional): true end of the episode, boolean: no bootstrapping from
            ``V(s_{t+1})``. Defaults to ``done``.
        log_ratio (Tensor, optional): ``log rho_t = log p~(s_{t+1}|s_t,a_t) - log p(s_{t+1}|s_t,a_t)``;
            entries on done steps are ignored. Defaults to zeros (every ``rho_t = 1``: plain GAE).
        ratio_clip (float, optional): per-step truncation ``rho -> min(rho, ratio_clip)``
            (V-trace style). Defaults to ``None`` (no truncation, unbiased).
        state_correction (bool): also return the state-distribution weight
            ``min(prod_{i=start}^{t-1} rho_i, state_ratio_clip)``. Defaults to ``False``.
        state_ratio_clip (float, optional): cap of the state weight. Defaults to ``2.0``.
        time_dim (int): time dimension. Defaults to ``-2``.

    All tensors are ``[*B, T, F]`` (usually ``F = 1``), of one shape.

    ``terminated`` and ``log_ratio`` are keyword arguments. The 8-positional form of earlier
    versions, ``(gamma, lmbda, v, nv, r, done, terminated, log_ratio)``, is still accepted; a 7th
    positional argument alone is refused (it could be either, and a log-ratio read as
    ``terminated`` gives silently wrong advantages).

    Raises:
        ValueError: naming the argument: ``gamma`` or ``lmbda`` outside ``[0, 1]``, tensors of
            different shapes or with fewer than 2 dims, a 2-dim ``[B, T]`` tensor without its
            feature dim (it would read the batch as time), ``done``/``terminated`` holding values
            other than 0 and 1, ``ratio_clip``/``state_ratio_clip`` ``<= 0``, or 7 positional
            arguments.

    Returns:
        ``(advantage, value_target)``, or ``(advantage, value_target, state_weight)`` when
        ``state_correction=True``.

    Examples:
        >>> import torch
        >>> from torchrl.objectives.value.functional import generalized_advantage_estimate
        >>> B, T = 3, 7
        >>> v, nv, r = torch.randn(3, B, T, 1)
        >>> done = torch.rand(B, T, 1) < 0.2
        >>> adv, target = ratio_weighted_gae(0.9, 0.8, v, nv, r, done, log_ratio=torch.zeros(B, T, 1))
        >>> ref, _ = generalized_advantage_estimate(0.9, 0.8, v, nv, r, done, done)
        >>> torch.allclose(adv, ref, atol=1e-6)
        True
        >>> adv, target, w = ratio_weighted_gae(
        ...     0.9, 0.8, v, nv, r, done, terminated=done, log_ratio=torch.full((B, T, 1), 0.1),
        ...     state_correction=True,
        ... )
        >>> w[:, 0].squeeze(-1)  # the first step of the batch has weight 1
        tensor([1., 1., 1.])
        >>> adv_d, _ = ratio_weighted_gae(0.9, 0.8, v, nv, r, done, log_ratio=torch.ones(B, T, 1))
        >>> adv_0, _ = ratio_weighted_gae(0.9, 0.8, v, nv, r, done,
        ...                               log_ratio=torch.ones(B, T, 1).masked_fill(done, 0.0))
        >>> torch.equal(adv_d, adv_0)  # done steps are masked here: the caller need not
        True
    """
    terminated, log_ratio = _legacy_positional("ratio_weighted_gae", legacy, terminated, log_ratio)
    out = ratio_weighted_gae_terms(
        gamma,
        lmbda,
        state_value,
        next_state_value,
        reward,
        done,
        terminated=terminated,
        log_ratio=log_ratio,
        ratio_clip=ratio_clip,
        state_correction=state_correction,
        state_ratio_clip=state_ratio_clip,
        time_dim=time_dim,
    )
    if state_correction:
        return out.advantage, out.value_target, out.state_weight
    return out.advantage, out.value_target


def ratio_weighted_gae_loop(
    gamma: float,
    lmbda: float,
    state_value: torch.Tensor,
    next_state_value: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    *legacy: torch.Tensor,
    terminated: torch.Tensor | None = None,
    log_ratio: torch.Tensor | None = None,
    ratio_clip: float | None = None,
    state_correction: bool = False,
    state_ratio_clip: float | None = 2.0,
) -> RatioWeightedGAEOutput:
    """Reference implementation of :func:`ratio_weighted_gae_terms` with explicit Python loops.

    Written from the definitions, step by step (time at dim -2): the sum over ``t' >= t`` of
    ``(gamma lambda)^{t'-t} W_{t,t'} delta_{t'}`` and the forward product for the state weight. Used
    by the tests; quadratic in T.

    Examples:
        >>> import torch
        >>> v, nv, r, lr = torch.randn(4, 2, 5, 1)
        >>> d = torch.rand(2, 5, 1) < 0.3
        >>> a = ratio_weighted_gae_loop(0.9, 0.7, v, nv, r, d, terminated=d, log_ratio=lr)
        >>> b = ratio_weighted_gae_terms(0.9, 0.7, v, nv, r, d, terminated=d, log_ratio=lr)
        >>> all(torch.allclose(x, y, atol=1e-5) for x, y in zip(a, b))
        True
    """
    terminated, log_ratio = _legacy_positional("ratio_weighted_gae_loop", legacy, terminated, log_ratio)
    if terminated is None:
        terminated = done
    if log_ratio is None:
        log_ratio = torch.zeros_like(reward)
    log_ratio = log_ratio.masked_fill(done.bool(), 0.0)  # rho = 1 on done steps
    T = state_value.shape[-2]
    rho = log_ratio.exp()
    if ratio_clip is not None:
        rho = rho.clamp_max(ratio_clip)
    delta = reward + gamma * (~terminated.bool()).to(reward.dtype) * next_state_value - state_value
    adv = torch.zeros_like(state_value)
    psi = torch.zeros_like(state_value)
    not_done = (~done.bool()).to(state_value.dtype)
    for t in range(T):
        # A_t = sum_{t'>=t} (gamma lambda)^{t'-t} prod_{i=t}^{t'} rho_i delta_{t'}, cut after a done
        acc = torch.zeros_like(state_value[..., 0, :])
        trace = torch.ones_like(acc)  # (gamma lambda)^{t'-t} W_{t,t'-1} 1[no done in t..t'-1]
        for tp in range(t, T):
            acc = acc + trace * rho[..., tp, :] * delta[..., tp, :]
            trace = trace * rho[..., tp, :] * gamma * lmbda * not_done[..., tp, :]
        adv[..., t, :] = acc
        # psi_t: the same sum without the first ratio rho_t
        acc = delta[..., t, :].clone()
        trace = gamma * lmbda * not_done[..., t, :]
        for tp in range(t + 1, T):
            trace = trace * rho[..., tp, :]
            acc = acc + trace * delta[..., tp, :]
            trace = trace * gamma * lmbda * not_done[..., tp, :]
        psi[..., t, :] = acc
    prefix = torch.zeros_like(state_value)
    running = torch.zeros_like(state_value[..., 0, :])
    for t in range(T):
        prefix[..., t, :] = running
        running = (running + log_ratio[..., t, :]) * (~done[..., t, :].bool()).to(running.dtype)
    if state_correction:
        w = prefix.exp()
        if state_ratio_clip is not None:
            w = w.clamp_max(state_ratio_clip)
    else:
        w = torch.ones_like(state_value)
    return RatioWeightedGAEOutput(adv, adv + state_value, psi, w, prefix + log_ratio)


def ratio_weighted_return(
    gamma: float,
    reward: torch.Tensor,
    done: torch.Tensor,
    log_ratio: torch.Tensor,
    *,
    ratio_clip: float | None = None,
    time_dim: int = -2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Monte-Carlo return under p~ by transition adjustment sampling (Eq. 3.11, Algorithm 1).

    ``G_t = sum_{t' >= t} gamma^{t'-t} W_{t,t'} r_{t'}`` (the sum stops at ``done``; nothing is
    bootstrapped; ``rho = 1`` on done steps, masked here), computed as ratio-weighted GAE with
    ``lambda = 1`` and a zero critic. Also returns
    ``psi_t = r_t + gamma (1 - done_t) G_{t+1}`` (so ``G_t = rho_t psi_t``), the adversary's target.

    Returns:
        ``(G, psi)`` shaped like ``reward``.

    Examples:
        >>> import torch
        >>> r = torch.ones(3, 1)
        >>> d = torch.zeros(3, 1, dtype=torch.bool)
        >>> G, psi = ratio_weighted_return(0.5, r, d, torch.full((3, 1), 0.5))
        >>> torch.allclose(G[-1], torch.tensor(0.5).exp())
        True
    """
    zeros = torch.zeros_like(reward)
    out = ratio_weighted_gae_terms(
        gamma,
        1.0,
        zeros,
        zeros,
        reward,
        done,
        terminated=done,
        log_ratio=log_ratio,
        ratio_clip=ratio_clip,
        time_dim=time_dim,
    )
    return out.advantage, out.transition_advantage


def transition_gradient_surrogate(
    log_prob: torch.Tensor,
    behavior_log_prob: torch.Tensor,
    transition_advantage: torch.Tensor,
    weight: torch.Tensor | None = None,
    *,
    transition_kl: torch.Tensor | None = None,
    beta: float | torch.Tensor = 0.0,
    clip_epsilon: float | None = None,
    anchor_log_prob: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-sample surrogate whose gradient is the transition gradient (Thm. 3 with Thm. 4's ratios).

    ``loss_i = sg(w_i psi_i) * exp(log p~_theta(xi_i) - log q(xi_i)) + beta * sg(w_i) * KL_i`` where
    ``q`` is the kernel the data came from (the nominal ``p``, or the adversary that collected
    them), ``psi`` the transition advantage (target minus baseline ``V(s_t)``) and ``w`` the state
    weight. Its gradient is ``sg(w rho psi) grad log p~_theta + beta sg(w) grad KL`` with
    ``rho = p~_theta / q``: the score-function estimator of ``grad_theta E[Q_{pi,p~}]`` of Theorem 3
    importance-weighted by Theorem 4. The baseline keeps it unbiased because
    ``E_q[rho grad log p~_theta | s, a] = sum_x grad p~_theta(x | s, a) = 0``. The value of the loss
    is the importance-sampled (baselined) objective, so it equals ``w psi`` at ``p~ = q``.
    Minimising it lowers the agent's return: the adversary *descends* this loss.

    Args:
        log_prob (Tensor): ``log p~_theta(xi_t | s_t, a_t)``, differentiable in theta.
        behavior_log_prob (Tensor): log-probability of ``xi_t`` under the collecting kernel
            (no gradient flows through it).
        transition_advantage (Tensor): ``psi_t`` (detached inside).
        weight (Tensor, optional): state weight ``w_t`` (and any discount weighting), detached
            inside. Defaults to 1.

    Keyword Args:
        transition_kl (Tensor, optional): closed-form ``KL(p~_theta(.|s_t,a_t) || p(.|s_t,a_t))``,
            differentiable.
        beta (scalar): KL weight. Defaults to 0.
        clip_epsilon (float, optional): PPO's clipped surrogate, for the adversary. With
            ``r = p~_theta / p~_old`` (``p~_old``: the adversary when the batch was prepared,
            ``anchor_log_prob``) and ``g = sg(w psi p~_old / q)``, the score term becomes
            ``max(g r, g clip(r, 1 - eps, 1 + eps))`` (the adversary *minimises*, so the pessimistic
            bound is the max). At ``r = 1`` (each batch's first step) its gradient is the transition
            gradient above; once a sample's ratio leaves ``[1 - eps, 1 + eps]`` in the direction its
            ``psi`` pushes, the sample stops pulling. This bounds how far the adversary moves on one
            batch's stale ``psi`` (320 steps by default): without it the adversary runs to the
            optimum of the penalised objective within a batch, which at a small ``beta`` is a
            saturated cell grid (``docs/results/kl_budget/``). ``None`` (default): unclipped.
        anchor_log_prob (Tensor, optional): ``log p~_old(xi_t | s_t, a_t)`` (no gradient), in the
            units of ``log_prob`` (only differences matter); required with ``clip_epsilon``.

    Returns:
        Tensor: the per-sample loss (reduce it with a mean).

    Examples:
        >>> import torch
        >>> logits = torch.zeros(3, requires_grad=True)
        >>> xi = torch.tensor([0, 2])
        >>> lp = logits.log_softmax(-1)[xi].unsqueeze(-1)
        >>> psi = torch.tensor([[1.0], [-1.0]])
        >>> loss = transition_gradient_surrogate(lp, lp.detach(), psi).mean()
        >>> loss.backward()
        >>> logits.grad
        tensor([ 0.5000,  0.0000, -0.5000])
    """
    psi = transition_advantage.detach()
    w = torch.ones_like(psi) if weight is None else weight.detach()
    if clip_epsilon is None:
        loss = (w * psi) * (log_prob - behavior_log_prob.detach()).exp()
    else:
        if anchor_log_prob is None:
            raise ValueError("clip_epsilon needs anchor_log_prob (the adversary's log-prob when the batch was prepared)")
        if not clip_epsilon > 0:
            raise ValueError(f"clip_epsilon must be > 0 or None, got {clip_epsilon}")
        anchor = anchor_log_prob.detach()
        g = (w * psi) * (anchor - behavior_log_prob.detach()).exp()
        r = (log_prob - anchor).exp()
        loss = torch.maximum(g * r, g * r.clamp(1.0 - clip_epsilon, 1.0 + clip_epsilon))
    if transition_kl is not None:
        loss = loss + beta * w * transition_kl
    return loss


def effective_sample_size(log_weight: torch.Tensor) -> torch.Tensor:
    """Normalised effective sample size ``(sum w)^2 / (N sum w^2)`` in ``(0, 1]``, from log-weights.

    Examples:
        >>> import torch
        >>> effective_sample_size(torch.zeros(10))
        tensor(1.)
        >>> float(effective_sample_size(torch.tensor([0.0, -100.0])))  # one weight dominates
        0.5
    """
    lw = log_weight.detach().reshape(-1).to(torch.float64)
    n = lw.numel()
    ess = (2 * lw.logsumexp(0) - (2 * lw).logsumexp(0)).exp() / n
    return ess.to(log_weight.dtype)
