"""Sharper tests of ``objectives/functional.py``, each against an exact value.

Written for the mutation check (``make mutation``, docs/results/mutation/): every test here kills
mutants that the rest of the suite let live (a default changed, a keyword not forwarded, a
validation bound moved, a reduction computed in the wrong precision).
"""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from torchrl_tg.objectives import (
    ratio_weighted_gae,
    ratio_weighted_gae_loop,
    ratio_weighted_gae_terms,
    ratio_weighted_return,
)
from torchrl_tg.objectives.functional import effective_sample_size, transition_gradient_surrogate


def _inputs(shape, *, log_ratio_scale=0.8, p_done=0.2):
    v, nv, r = torch.randn(3, *shape, dtype=torch.float64)
    done = torch.rand(shape) < p_done
    terminated = done & (torch.rand(shape) < 0.5)
    log_ratio = log_ratio_scale * torch.randn(shape, dtype=torch.float64).abs()  # rho > 1: the clip bites
    return v, nv, r, done, terminated, log_ratio


def _state_weight_by_hand(log_ratio, done, clip):
    """``w_t = min(prod_{i=start(t)}^{t-1} rho_i, clip)`` with a plain loop over [B, T, 1]."""
    B, T, _ = log_ratio.shape
    w = torch.ones_like(log_ratio)
    for b in range(B):
        prod = 1.0
        for t in range(T):
            w[b, t, 0] = prod if clip is None else min(prod, clip)
            prod = 1.0 if done[b, t, 0] else prod * math.exp(float(log_ratio[b, t, 0]))
    return w


def test_public_wrapper_forwards_state_correction_and_its_default_clip_of_two():
    v, nv, r, done, term, lr = _inputs((3, 8, 1))
    adv, target, w = ratio_weighted_gae(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True)
    expected = _state_weight_by_hand(lr.masked_fill(done, 0.0), done, 2.0)
    assert (expected == 2.0).any() and (expected < 2.0).any()  # the default clip bites somewhere
    torch.testing.assert_close(w, expected)
    # the terms function and the loop reference have the same default
    for fn in (ratio_weighted_gae_terms, ratio_weighted_gae_loop):
        out = fn(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True)
        torch.testing.assert_close(out.state_weight, expected)


@pytest.mark.parametrize("clip", [None, 5.0])
def test_public_wrapper_forwards_state_ratio_clip(clip):
    v, nv, r, done, term, lr = _inputs((3, 8, 1))
    _, _, w = ratio_weighted_gae(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True,
                                 state_ratio_clip=clip)
    expected = _state_weight_by_hand(lr.masked_fill(done, 0.0), done, clip)
    assert (expected > 2.0).any()
    torch.testing.assert_close(w, expected)


@pytest.mark.parametrize("ratio_clip,state_ratio_clip", [(None, 2.0), (1.2, 1.5), (None, None)])
def test_time_dim_forwards_every_option(ratio_clip, state_ratio_clip):
    v, nv, r, done, term, lr = _inputs((3, 9, 1))
    kw = dict(ratio_clip=ratio_clip, state_correction=True, state_ratio_clip=state_ratio_clip)
    ref = ratio_weighted_gae_loop(0.9, 0.8, v, nv, r, done, term, lr, **kw)
    tr = [t.transpose(0, 1) for t in (v, nv, r, done, term, lr)]
    terms = ratio_weighted_gae_terms(0.9, 0.8, *tr, time_dim=0, **kw)
    public = ratio_weighted_gae(0.9, 0.8, *tr, time_dim=0, **kw)
    for name, a, b in zip(ref._fields, ref, terms, strict=True):
        torch.testing.assert_close(b.transpose(0, 1), a, msg=name)
    for a, b in zip((ref.advantage, ref.value_target, ref.state_weight), public, strict=True):
        torch.testing.assert_close(b.transpose(0, 1), a)


def test_loop_reference_defaults_equal_the_vectorised_defaults():
    v, nv, r, done, term, lr = _inputs((2, 7, 1))
    ref = ratio_weighted_gae_loop(0.9, 0.8, v, nv, r, done, term, lr)
    out = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, term, lr)
    assert torch.equal(ref.state_weight, torch.ones_like(v))  # no state correction by default
    for name, a, b in zip(ref._fields, ref, out, strict=True):
        torch.testing.assert_close(b, a, msg=name)


def test_single_step_batches():
    # T = 1: A = rho * delta, psi = delta, w = 1, L = log rho (rho = 1 on a done step)
    v, nv, r, done, term, lr = _inputs((4, 1, 1), p_done=0.5)
    for fn in (ratio_weighted_gae_loop, ratio_weighted_gae_terms):
        out = fn(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True)
        delta = r + 0.9 * (~term).double() * nv - v
        rho = lr.masked_fill(done, 0.0).exp()
        torch.testing.assert_close(out.advantage, rho * delta)
        torch.testing.assert_close(out.transition_advantage, delta)
        torch.testing.assert_close(out.state_weight, torch.ones_like(v))
        torch.testing.assert_close(out.log_cumulative_ratio, lr.masked_fill(done, 0.0))


def _return_by_hand(gamma, r, done, lr, clip):
    B, T, _ = r.shape
    rho = lr.masked_fill(done, 0.0).exp()
    if clip is not None:
        rho = rho.clamp_max(clip)
    G = torch.zeros_like(r)
    for b, t in itertools.product(range(B), range(T)):
        g, W = 0.0, 1.0
        for tp in range(t, T):
            W = W * float(rho[b, tp, 0])
            g += gamma ** (tp - t) * W * float(r[b, tp, 0])
            if done[b, tp, 0]:
                break
        G[b, t, 0] = g
    return G


def test_ratio_weighted_return_forwards_ratio_clip_and_time_dim():
    r = torch.randn(2, 6, 1, dtype=torch.float64)
    lr = 0.6 * torch.randn(2, 6, 1, dtype=torch.float64)
    done = torch.zeros(2, 6, 1, dtype=torch.bool)
    done[1, 3] = True
    G, _ = ratio_weighted_return(0.8, r, done, lr, ratio_clip=1.1)
    torch.testing.assert_close(G, _return_by_hand(0.8, r, done, lr, 1.1))
    G_t, _ = ratio_weighted_return(0.8, r.transpose(0, 1), done.transpose(0, 1), lr.transpose(0, 1),
                                   ratio_clip=1.1, time_dim=0)
    torch.testing.assert_close(G_t.transpose(0, 1), G)


def test_surrogate_kl_term_is_off_by_default_and_weighted_by_beta():
    lp = torch.randn(5, 1, dtype=torch.float64)
    psi, kl, w = torch.randn(3, 5, 1, dtype=torch.float64)
    w = w.abs()
    plain = transition_gradient_surrogate(lp, lp, psi, w)
    torch.testing.assert_close(plain, w * psi)
    torch.testing.assert_close(transition_gradient_surrogate(lp, lp, psi, w, transition_kl=kl), plain)
    torch.testing.assert_close(
        transition_gradient_surrogate(lp, lp, psi, w, transition_kl=kl, beta=0.3), plain + 0.3 * w * kl
    )


@pytest.mark.parametrize("eps", [0.0, -0.1])
def test_surrogate_refuses_a_clip_epsilon_that_is_not_positive(eps):
    lp = torch.zeros(2, 1)
    with pytest.raises(ValueError, match="clip_epsilon"):
        transition_gradient_surrogate(lp, lp, lp, clip_epsilon=eps, anchor_log_prob=lp)


def test_effective_sample_size_closed_form():
    # weights 1 and 2: (1 + 2)^2 / (2 (1 + 4)) = 0.9
    torch.testing.assert_close(effective_sample_size(torch.tensor([0.0, math.log(2.0)])),
                               torch.tensor(0.9))


def test_effective_sample_size_is_computed_in_float64():
    # equal weights at a large log-weight: ESS is exactly 1; float32 arithmetic on 2e4 loses ~1e-3
    lw = torch.full((3,), 1.0e4 + 0.1234)
    ess = effective_sample_size(lw)
    assert ess.dtype == torch.float32
    assert abs(float(ess) - 1.0) < 1e-6


def test_log_ratio_is_cast_to_the_value_dtype():
    v, nv, r, done, term, lr = _inputs((2, 6, 1))
    lr32 = lr.float()
    out = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, term, lr32, state_correction=True)
    ref = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, term, lr32.double(), state_correction=True)
    for name, a, b in zip(ref._fields, ref, out, strict=True):
        assert b.dtype == torch.float64, name
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12, msg=name)
