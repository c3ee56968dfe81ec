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


# --- fifth run (code at 84118fb): the argument checks, each bound and each message in full


_FNS = [ratio_weighted_gae, ratio_weighted_gae_terms, ratio_weighted_gae_loop]


def _checked_inputs(shape=(3, 5, 1)):
    g = torch.Generator().manual_seed(7)
    v, nv, r = (torch.randn(shape, generator=g) for _ in range(3))
    done = torch.zeros(shape, dtype=torch.bool)
    done[0, 2] = done[1, 4] = True
    terminated = torch.zeros(shape, dtype=torch.bool)
    terminated[1, 4] = True
    return v, nv, r, done, terminated, 0.2 * torch.randn(shape, generator=g)


@pytest.mark.parametrize("fn", _FNS, ids=lambda f: f.__name__)
def test_legacy_positional_forms(fn):
    """Keywords; the 8-positional form; one of the two also given by keyword, refused either way;
    seven positional arguments refused; nine refused with the count."""
    v, nv, r, done, term, lr = _checked_inputs()
    name = fn.__name__
    ref = fn(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr)
    old = fn(0.9, 0.8, v, nv, r, done, term, lr)
    assert all(torch.equal(a, b) for a, b in zip(ref, old))
    for kw in (dict(terminated=term), dict(log_ratio=lr)):
        with pytest.raises(TypeError, match=rf"^{name}: terminated/log_ratio given both by position and by keyword\.$"):
            fn(0.9, 0.8, v, nv, r, done, term, lr, **kw)
    with pytest.raises(ValueError, match=rf"^{name}: a 7th positional argument is ambiguous \(terminated or "
                       r"log_ratio\?\); pass terminated= and log_ratio= by keyword\.$"):
        fn(0.9, 0.8, v, nv, r, done, term)
    with pytest.raises(TypeError, match=rf"^{name} takes at most 8 positional arguments \(gamma, lmbda, "
                       r"state_value, next_state_value, reward, done, terminated, log_ratio\), got 9\.$"):
        fn(0.9, 0.8, v, nv, r, done, term, lr, lr)
    # terminated and log_ratio default to done and to zeros
    a = fn(0.9, 0.8, v, nv, r, done)
    b = fn(0.9, 0.8, v, nv, r, done, terminated=done, log_ratio=torch.zeros_like(r))
    assert all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("name", ["gamma", "lmbda"])
def test_unit_interval_bounds_and_messages(name):
    v, nv, r, done, term, lr = _checked_inputs()

    def call(x):
        args = dict(gamma=0.9, lmbda=0.8) | {name: x}
        return ratio_weighted_gae_terms(args["gamma"], args["lmbda"], v, nv, r, done, terminated=term,
                                        log_ratio=lr)

    for ok in (0.0, 1.0, 0.5, torch.tensor(0.0), torch.tensor(1.0), torch.tensor([0.0, 1.0, 0.3])[:, None, None]):
        call(ok)
    for bad, shown in ((1.5, "1.5"), (-0.1, "-0.1"), (float("nan"), "nan"), (2, "2")):
        with pytest.raises(ValueError, match=rf"^{name} must be in \[0, 1\], got {shown}\.$"):
            call(bad)
    with pytest.raises(ValueError, match=rf"^{name} must be in \[0, 1\], got 1\.5\.$"):  # a 0-dim tensor shown as its value
        call(torch.tensor(1.5))
    with pytest.raises(ValueError, match=rf"^{name} must be in \[0, 1\], got a tensor with values in "
                       r"\[-0\.5, 0\.75\]\.$"):
        call(torch.tensor([0.75, -0.5, 0.25])[:, None, None])
    with pytest.raises(ValueError, match=rf"^{name} must be in \[0, 1\], got a tensor with values in \[0\.5, 2\.0\]\.$"):
        call(torch.tensor([0.5, 2.0, 0.5])[:, None, None])


def test_clip_bounds_and_messages():
    v, nv, r, done, term, lr = _checked_inputs()
    for name in ("ratio_clip", "state_ratio_clip"):
        for ok in (None, 0.5, 1e-3):
            ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr, **{name: ok})
        for bad in (0.0, -1.0):
            with pytest.raises(ValueError, match=rf"^{name} must be > 0 or None, got {bad}\.$"):
                ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr, **{name: bad})


def test_shape_checks_and_messages():
    v, nv, r, done, term, lr = _checked_inputs()
    msg = ("state_value, next_state_value, reward, done, terminated and log_ratio must share one shape "
           "[*B, T, F], got state_value=[3, 5, 1], next_state_value=[3, 5, 1], reward=[3, 5, 1], done=[3, 5, 1], "
           "terminated=[3, 5, 1], log_ratio=[3, 4, 1].")
    with pytest.raises(ValueError) as err:
        ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr[:, :4])
    assert str(err.value) == msg
    # one dim: refused by name; two dims with a feature dim of 1 ([T, 1], or [1, T] with time last) and
    # three or four dims with time at each legal index: accepted
    with pytest.raises(ValueError, match=r"^state_value and the other tensors must be \[\*B, T, F\] \(at least "
                       r"2 dims\), got \[5\]\.$"):
        ratio_weighted_gae_terms(0.9, 0.8, v[0, :, 0], nv[0, :, 0], r[0, :, 0], done[0, :, 0])
    a = ratio_weighted_gae_terms(0.9, 0.8, v[0], nv[0], r[0], done[0], terminated=term[0], log_ratio=lr[0])
    for td in (-2, 0):
        b = ratio_weighted_gae_terms(0.9, 0.8, v[0], nv[0], r[0], done[0], terminated=term[0], log_ratio=lr[0],
                                     time_dim=td)
        assert all(torch.equal(x, y) for x, y in zip(a, b))
    for td in (-1, 1):
        c = ratio_weighted_gae_terms(0.9, 0.8, *(t[0].mT for t in (v, nv, r, done)), terminated=term[0].mT,
                                     log_ratio=lr[0].mT, time_dim=td)
        assert all(torch.equal(x.mT, y) for x, y in zip(c, a))
    full = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr)
    for td in (-2, 1):
        out = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr, time_dim=td)
        assert all(torch.equal(x, y) for x, y in zip(out, full))
    moved = [t.movedim(1, 0) for t in (v, nv, r, done, term, lr)]  # [T, B, 1]: time at 0 (= -3)
    for td in (0, -3):
        out = ratio_weighted_gae_terms(0.9, 0.8, *moved[:4], terminated=moved[4], log_ratio=moved[5], time_dim=td)
        assert all(torch.equal(x.movedim(0, 1), y) for x, y in zip(out, full))
    four = [t[None].expand(2, *t.shape).movedim(2, 0).contiguous() for t in (v, nv, r, done, term, lr)]  # [T, 2, B, 1]
    for td in (0, -4):
        out = ratio_weighted_gae_terms(0.9, 0.8, *four[:4], terminated=four[4], log_ratio=four[5], time_dim=td)
        for x, y in zip(out, full):
            torch.testing.assert_close(x.movedim(0, 2)[1], y, rtol=1e-6, atol=1e-6)
    for td in (3, -4):
        with pytest.raises(ValueError, match=rf"^time_dim={td} is out of range for tensors of shape \[3, 5, 1\]\.$"):
            ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, time_dim=td)
    # a [B, T] tensor: read as [T, F] with F > 1, refused with its reading
    with pytest.raises(ValueError) as err:
        ratio_weighted_gae_terms(0.9, 0.8, v[..., 0], nv[..., 0], r[..., 0], done[..., 0])
    assert str(err.value) == (
        "state_value has shape [3, 5] with time at time_dim=-2, read as [T=3, F=5]: a [B, T] tensor without its "
        "trailing feature dim is read with its batch as time. Add the feature dim (x.unsqueeze(-1), shape "
        "[B, T, 1]); a true [T, F] input with F > 1 takes a leading batch dim ([1, T, F]).")
    with pytest.raises(ValueError, match=r"with time at time_dim=1, read as \[T=5, F=3\]"):
        ratio_weighted_gae_terms(0.9, 0.8, v[..., 0], nv[..., 0], r[..., 0], done[..., 0], time_dim=1)


def test_flag_checks_and_messages():
    v, nv, r, done, term, lr = _checked_inputs()
    ref = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr)
    for cast in (torch.float32, torch.int64, torch.uint8):  # 0/1 numbers are flags
        out = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done.to(cast), terminated=term.to(cast), log_ratio=lr)
        assert all(torch.equal(x, y) for x, y in zip(out, ref))
    ones = torch.ones_like(done, dtype=torch.float32)
    ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, ones, terminated=ones, log_ratio=lr)  # all ones
    two = done.float() * 2.0
    with pytest.raises(ValueError) as err:
        ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, two, terminated=term, log_ratio=lr)
    assert str(err.value) == "done must be boolean (or 0/1 numbers), got torch.float32 values other than 0 and 1."
    with pytest.raises(ValueError) as err:
        ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=two, log_ratio=lr)
    assert str(err.value) == (
        "terminated must be boolean (or 0/1 numbers), got torch.float32 values other than 0 and 1 (a log-ratio "
        "passed as terminated? pass log_ratio= by keyword).")
    with pytest.raises(ValueError, match="^done must be boolean"):  # done is checked, not terminated
        ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, -done.float(), terminated=term, log_ratio=lr)


@pytest.mark.parametrize("state_correction", [False, True])
def test_float64_estimates_equal_the_loop_reference_to_rounding(state_correction):
    """In float64 every term equals the loop reference to ~1e-13: no factor is rounded through
    float32 on the way (a Python ``gamma`` times a boolean mask is a default-dtype float32 tensor)."""
    torch.manual_seed(11)
    v, nv, r, done, term, lr = _inputs((4, 9, 1), log_ratio_scale=0.3)
    kw = dict(terminated=term, log_ratio=lr, ratio_clip=1.7, state_correction=state_correction, state_ratio_clip=1.9)
    ref = ratio_weighted_gae_loop(0.99, 0.95, v, nv, r, done, **kw)
    out = ratio_weighted_gae_terms(0.99, 0.95, v, nv, r, done, **kw)
    for name, a, b in zip(ref._fields, out, ref):
        assert a.dtype == torch.float64, name
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12, msg=name)
    # the loop reference itself against the definitions at one step: delta_t = r + gamma (1 - term) V' - V
    t = 8  # the last step: A_T = rho_T delta_T
    rho = torch.where(done[:, t], torch.ones_like(lr[:, t]), lr[:, t].exp().clamp_max(1.7))
    delta = r[:, t] + 0.99 * (~term[:, t]).double() * nv[:, t] - v[:, t]
    torch.testing.assert_close(ref.advantage[:, t], rho * delta, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(ref.transition_advantage[:, t], delta, rtol=1e-14, atol=1e-14)


def test_time_dim_given_as_the_last_index():
    """``time_dim=2`` on ``[B, F, T]`` tensors is ``time_dim=-1``, and the ``[B, T, F]`` result moved."""
    v, nv, r, done, term, lr = _checked_inputs()
    full = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, terminated=term, log_ratio=lr)
    moved = [t.mT for t in (v, nv, r, done, term, lr)]
    for td in (2, -1):
        out = ratio_weighted_gae_terms(0.9, 0.8, *moved[:4], terminated=moved[4], log_ratio=moved[5], time_dim=td)
        assert all(torch.equal(x.mT, y) for x, y in zip(out, full))
