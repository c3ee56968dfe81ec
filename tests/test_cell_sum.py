"""The cell-sum transition gradient (:mod:`torchrl_tg.objectives.cell_sum`) against exact values.

- the per-cell next observations move only the velocity entry, by the noise difference, clipped;
- thesis mode, one velocity dimension: the estimator *is* the exact gradient of ``E_{p~}[V(s')]``;
- exact mode, two dimensions: its mean over draws equals the gradient computed by quadrature (the
  cells' conditional means of ``V`` on a fine quantile grid), as the score-function estimator's
  mean does, with a variance several times smaller.

The attack trainer's use of it is tested in ``tests/test_attack.py``.
"""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives.cell_sum import cell_next_observations, cell_sum_surrogate

STD = 0.1


def _value(obs: torch.Tensor) -> torch.Tensor:
    """A smooth, non-linear critic of the two velocity entries (observation indices 1 and 2)."""
    v1, v2 = obs[..., 1], obs[..., 2]
    return torch.sin(8 * v1) + 20 * v2.square() + 5 * v1 * v2 + obs[..., 0]


def _kernel(ratio_mode: str, dims: int, k: int = 9, seed: int = 0):
    adv = make_transition_adversary(3, 1, dims, std=STD, num_sigma_points=k, ratio_mode=ratio_mode)
    g = torch.Generator().manual_seed(seed)
    logits = (torch.randn(1, dims, k, generator=g, dtype=torch.float64) * 0.7).requires_grad_(True)
    return adv, logits


def test_cell_next_observations_moves_only_the_velocity_entry():
    obs = torch.tensor([[1.0, 9.95, -2.0, 4.0]])
    noise = torch.tensor([[0.05, -0.1]])
    cells = torch.tensor([[[0.0, 0.2, -0.3], [0.1, 0.0, 0.4]]])  # [B=1, D=2, K=3]
    out = cell_next_observations(obs, noise, cells, (1, None), clip=(-10.0, 10.0))
    assert out.shape == (1, 2, 3, 4)
    # dimension 0 lives at observation index 1: 9.95 - 0.05 + cell, clipped at 10
    torch.testing.assert_close(out[0, 0, :, 1], torch.tensor([9.9, 10.0, 9.6]))
    for j in (0, 2, 3):
        assert torch.equal(out[0, 0, :, j], obs[0, j].expand(3))
    # dimension 1 is not observed: its cells all see the drawn observation
    assert torch.equal(out[0, 1], obs.expand(3, 4))
    with pytest.raises(ValueError, match="must agree"):
        cell_next_observations(obs, noise, cells, (1,))


def test_thesis_mode_one_dimension_is_the_exact_gradient():
    adv, logits = _kernel("thesis", 1)
    dist = adv.dist_from_logits(logits.detach())
    cells = dist.cell_noise(torch.rand(1, 1, dtype=torch.float64))  # the sigma points
    nominal_next = torch.tensor([[0.3, 0.2, -0.1]], dtype=torch.float64)
    drawn = cells[:, :, 4]                                           # any cell's noise
    next_obs = nominal_next.clone()
    next_obs[:, 1] += drawn[:, 0]
    values = _value(cell_next_observations(next_obs, drawn, cells, (1,)))
    est = torch.autograd.grad(cell_sum_surrogate(adv.cell_log_probs(logits), values).sum(), logits)[0]
    # exact: E[V] = sum_k w_k V(s'_nominal + point_k)
    points = cells[0, 0]
    exact_obs = nominal_next.expand(9, 3).clone()
    exact_obs[:, 1] += points
    expected = (adv.cell_log_probs(logits)[0, 0].exp() * _value(exact_obs)).sum()
    ref = torch.autograd.grad(expected, logits)[0]
    torch.testing.assert_close(est, ref, rtol=1e-10, atol=1e-12)


def _quadrature_gradient(adv, logits, nominal_next, m=400):
    """d/dlogits of E_{p~}[V(s')] for two dims: sum_{k1,k2} w1 w2 E[V | cells] by a midpoint rule
    on each cell's quantiles (the cells' conditional law is the nominal's truncated)."""
    k = logits.shape[-1]
    dist = adv.dist_from_logits(logits.detach())
    grid = (torch.arange(m, dtype=torch.float64) + 0.5) / m
    pts = dist.cell_noise(grid.reshape(m, 1).expand(m, 2))[:, 0, :]  # [m, K]: quantiles in each cell
    a = pts.T.reshape(k, 1, m, 1)                                    # dim 0: cell k1, quantile i
    b = pts.T.reshape(1, k, 1, m)                                    # dim 1: cell k2, quantile j
    obs = torch.stack(torch.broadcast_tensors(nominal_next[0, 0] + 0 * a + 0 * b, nominal_next[0, 1] + a + 0 * b,
                                              nominal_next[0, 2] + b + 0 * a), -1)
    cond = _value(obs).mean((-2, -1))                                # [K, K]: E[V | k1, k2]
    w = adv.cell_log_probs(logits)[0].exp()                         # [2, K]
    return torch.autograd.grad((w[0].unsqueeze(1) * w[1].unsqueeze(0) * cond).sum(), logits)[0]


def test_exact_mode_is_unbiased_with_lower_variance_than_the_score_function():
    torch.manual_seed(0)
    adv, logits = _kernel("exact", 2, seed=1)
    nominal_next = torch.tensor([[0.3, 0.05, -0.1]], dtype=torch.float64)
    truth = _quadrature_gradient(adv, logits, nominal_next)
    n = 4000
    lg = logits.detach().expand(n, 2, 9).clone().requires_grad_(True)
    dist = adv.dist_from_logits(lg.detach())
    noise = dist.sample()                                            # [n, 2] from p~
    next_obs = nominal_next.expand(n, 3).clone()
    next_obs[:, 1:] += noise
    # cell sum: one uniform per dimension, the other dimension at its draw
    cells = dist.cell_noise(torch.rand(n, 2, dtype=torch.float64))
    values = _value(cell_next_observations(next_obs, noise, cells, (1, 2)))
    cs = torch.autograd.grad(cell_sum_surrogate(adv.cell_log_probs(lg), values).sum(), lg)[0]
    # score function: grad log p~(xi) * (V(s') - baseline)
    v = _value(next_obs)
    log_p = adv.dist_from_logits(lg).log_prob(noise).sum(-1)
    sf = torch.autograd.grad((log_p * (v - v.mean()).detach()).sum(), lg)[0]
    for est in (cs, sf):
        mean, se = est.mean(0), est.std(0) / n**0.5
        assert ((mean - truth[0]).abs() <= 4.5 * se + 1e-9).all(), (mean - truth[0]) / se
    ratio = float(sf.var(0).sum() / cs.var(0).sum())
    assert ratio > 20.0, ratio  # measured: 249 here (torch.manual_seed(0), 4000 draws)
