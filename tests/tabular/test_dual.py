"""The batched KL dual solver against brute-force primal points, scipy, and its edge cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar

from torchrl_tg.tabular import kl_dual_objective, kl_penalized_backup, kl_robust_backup


def _rows(seed, n, S, sparse=True):
    rng = np.random.default_rng(seed)
    p = rng.gamma(0.5, size=(n, S))
    if sparse:
        p *= rng.random((n, S)) > 0.3
        p[np.arange(n), rng.integers(0, S, n)] += 0.05
    p /= p.sum(-1, keepdims=True)
    g = rng.normal(size=(n, S))
    g[p == 0] = -10.0  # values off the support must be ignored
    return rng, p, g


@pytest.mark.parametrize("radius", [1e-4, 0.01, 0.1, 0.5])
def test_dual_beats_every_primal_point_and_attains_radius(radius, ball_sampler, kl_fn):
    rng, p, g = _rows(0, 12, 6)
    value, q = kl_robust_backup(p, g, radius)
    assert value.shape == (12,) and q.shape == (12, 6)
    kl_max = np.array([-np.log(p[i][(p[i] > 0) & (g[i] <= g[i][p[i] > 0].min())].sum()) for i in range(12)])
    for i in range(12):
        pts = ball_sampler(p[i], radius, 200, rng)
        assert (pts @ g[i] >= value[i] - 1e-9).all(), "a feasible point beats the dual solution"
        assert q[i] @ g[i] == pytest.approx(value[i], abs=1e-12)
        assert (q[i][p[i] == 0] == 0).all()
        if radius < kl_max[i]:
            assert kl_fn(q[i], p[i]) == pytest.approx(radius, rel=1e-8)
        else:
            assert kl_fn(q[i], p[i]) <= radius + 1e-12
            assert value[i] == pytest.approx(g[i][p[i] > 0].min(), abs=1e-12)


def test_dual_matches_scipy_dual_and_strong_duality():
    _, p, g = _rows(1, 20, 8, sparse=False)
    radius = 0.05
    value, _, lam = kl_robust_backup(p, g, radius, return_multiplier=True)
    for i in range(20):
        def neg_dual(lam_, i=i):
            return -float(kl_dual_objective(p[i], g[i], radius, lam_))
        res = minimize_scalar(neg_dual, bounds=(1e-8, 1e3), method="bounded", options={"xatol": 1e-12})
        assert -res.fun == pytest.approx(value[i], abs=1e-8)
        # the dual at the returned multiplier equals the primal value (strong duality)
        assert float(kl_dual_objective(p[i], g[i], radius, lam[i])) == pytest.approx(value[i], abs=1e-9)


def test_edge_cases():
    p = np.array([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5], [0.2, 0.8, 0.0]])
    g = np.array([[1.0, 2.0, 3.0], [4.0, 4.0, 4.0], [1.0, 2.0, 3.0], [5.0, 1.0, -9.0]])
    radius = np.array([0.0, 0.3, -np.log(0.2), -np.log(0.8)])
    value, q, lam = kl_robust_backup(p, g, radius, return_multiplier=True)
    # radius 0: q = p
    np.testing.assert_allclose(q[0], p[0])
    assert value[0] == pytest.approx(p[0] @ g[0]) and lam[0] == np.inf
    # constant g: value = the constant, q = p
    assert value[1] == pytest.approx(4.0) and np.allclose(q[1], p[1])
    # radius exactly -log p(argmin g): the minimum over the support, lambda = 0
    assert value[2] == pytest.approx(1.0) and np.allclose(q[2], [1, 0, 0]) and lam[2] == 0
    # the -9 sits outside the support and is ignored; radius = -log p(argmin) again
    assert value[3] == pytest.approx(1.0) and np.allclose(q[3], [0, 1, 0])
    # just below the threshold: interior solution, value slightly above the minimum
    v, qq = kl_robust_backup(p[2], g[2], -np.log(0.2) - 1e-3)
    assert 1.0 < float(v) < 1.05 and qq[0] < 1.0
    # ties in argmin: the conditional on all minimisers
    v, qq = kl_robust_backup(np.array([0.25, 0.25, 0.5]), np.array([0.0, 0.0, 1.0]), 5.0)
    assert float(v) == 0.0 and np.allclose(qq, [0.5, 0.5, 0.0])


def test_tiny_and_huge_scales():
    p = np.array([0.3, 0.7])
    for scale in (1e-9, 1.0, 1e6):
        g = np.array([0.0, 1.0]) * scale
        v, q = kl_robust_backup(p, g, 0.01)
        # scale invariance of the minimiser
        _, q1 = kl_robust_backup(p, np.array([0.0, 1.0]), 0.01)
        np.testing.assert_allclose(q, q1, rtol=1e-7)
        assert float(v) == pytest.approx(q1 @ g, rel=1e-7)
    v, q = kl_robust_backup(p, np.array([0.0, 1.0]), 1e-12)
    assert float(v) == pytest.approx(0.7, abs=1e-5)


def test_maximize_is_negated_minimize():
    _, p, g = _rows(2, 5, 4)
    vmax, qmax = kl_robust_backup(p, g, 0.1, maximize=True)
    vmin, qmin = kl_robust_backup(p, -g, 0.1)
    np.testing.assert_allclose(vmax, -vmin)
    np.testing.assert_allclose(qmax, qmin)


def test_torch_in_torch_out_and_batch_shapes():
    _, p, g = _rows(3, 6, 5)
    pt = torch.tensor(p.reshape(2, 3, 5), dtype=torch.float32)
    gt = torch.tensor(g.reshape(2, 3, 5), dtype=torch.float32)
    v, q = kl_robust_backup(pt, gt, torch.full((2, 3), 0.05))
    assert isinstance(v, torch.Tensor) and v.shape == (2, 3) and q.shape == (2, 3, 5)
    assert v.dtype == torch.float32
    vn, _ = kl_robust_backup(p, g, 0.05)
    np.testing.assert_allclose(v.reshape(-1).numpy(), vn, rtol=1e-5, atol=1e-6)


def test_penalized_closed_form_against_brute_force(ball_sampler, kl_fn):
    rng, p, g = _rows(4, 8, 5)
    beta = 0.7
    value, q = kl_penalized_backup(p, g, beta)
    for i in range(8):
        obj = q[i] @ g[i] + beta * kl_fn(q[i], p[i])
        assert obj == pytest.approx(value[i], abs=1e-10)
        pts = ball_sampler(p[i], 2.0, 300, rng)
        assert (pts @ g[i] + beta * kl_fn(pts, p[i]) >= value[i] - 1e-10).all()
    # maximize: q ~ p exp(g / beta) and value = beta log E exp(g / beta)
    vmax, qmax = kl_penalized_backup(p, g, beta, maximize=True)
    np.testing.assert_allclose(vmax, (qmax * g).sum(-1) - beta * kl_fn(qmax, p), atol=1e-10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(p=np.array([0.5, 0.6]), g=np.zeros(2), radius=0.1), "sum to 1"),
        (dict(p=np.array([1.5, -0.5]), g=np.zeros(2), radius=0.1), "negative"),
        (dict(p=np.array([0.5, 0.5]), g=np.zeros(3), radius=0.1), "equal shapes"),
        (dict(p=np.array([0.5, 0.5]), g=np.zeros(2), radius=-0.1), "radius"),
        (dict(p=np.array([0.5, 0.5]), g=np.array([0.0, np.nan]), radius=0.1), "non-finite"),
    ],
)
def test_validation_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        kl_robust_backup(**kwargs)
    with pytest.raises(ValueError, match="beta"):
        kl_penalized_backup(np.array([0.5, 0.5]), np.zeros(2), 0.0)
