"""``objectives/cell_sum.py`` against loop references over batch shapes ``[]``, ``[3]`` and ``[2, 3]``.

Written for the mutation check (docs/results/mutation/): the existing tests use one batch
dimension, where indexing the shape from the front or the back gives the same answer.
"""

from __future__ import annotations

import itertools

import pytest
import torch

from torchrl_tg.objectives.cell_sum import cell_next_observations, cell_sum_surrogate

BATCHES = [(), (3,), (2, 3)]
D, K, N_OBS = 3, 5, 6
INDICES = (4, None, 1)


def _next_obs_loop(obs, noise, cells, indices, clip):
    out = torch.empty(*obs.shape[:-1], D, K, N_OBS, dtype=obs.dtype)
    for b in itertools.product(*(range(n) for n in obs.shape[:-1])):
        for d, k in itertools.product(range(D), range(K)):
            row = obs[b].clone()
            i = indices[d]
            if i is not None:
                moved = row[i] + (cells[b][d, k] - noise[b][d]).to(obs.dtype)
                row[i] = moved if clip is None else moved.clamp(*clip)
            out[b][d, k] = row
    return out


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("clip", [None, (-0.5, 0.5)])
def test_cell_next_observations_equals_the_loop(batch, clip):
    obs = torch.randn(*batch, N_OBS)  # float32, as the envs observe after DoubleToFloat
    noise = 0.3 * torch.randn(*batch, D, dtype=torch.float64)
    cells = 0.3 * torch.randn(*batch, D, K, dtype=torch.float64)
    out = cell_next_observations(obs, noise, cells, INDICES, clip=clip)
    assert out.shape == (*batch, D, K, N_OBS) and out.dtype == obs.dtype
    assert torch.equal(out, _next_obs_loop(obs, noise, cells, INDICES, clip))


def test_cell_next_observations_refuses_mismatched_dimensions():
    obs, noise = torch.zeros(2, 3, N_OBS), torch.zeros(2, 3, D + 1)
    with pytest.raises(ValueError, match="must agree"):
        cell_next_observations(obs, noise, torch.zeros(2, 3, D, K), INDICES)


@pytest.mark.parametrize("batch", BATCHES)
def test_cell_sum_surrogate_value_and_gradient(batch):
    logits = torch.randn(*batch, D, K, dtype=torch.float32, requires_grad=True)
    log_w = logits.log_softmax(-1)
    c = torch.randn(*batch, D, K, dtype=torch.float64) + 3.0  # non-zero mean per dimension
    out = cell_sum_surrogate(log_w, c)
    assert out.shape == (*batch, 1) and out.dtype == torch.float32
    # value: sum_d sum_k w_k (c_k - mean_k c), by loops
    w = log_w.detach().exp().double()
    ref = torch.zeros(*batch, 1, dtype=torch.float64)
    for b in itertools.product(*(range(n) for n in batch)):
        total = 0.0
        for d in range(D):
            mean = sum(float(c[b][d, k]) for k in range(K)) / K
            total += sum(float(w[b][d, k]) * (float(c[b][d, k]) - mean) for k in range(K))
        ref[b][0] = total
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-5)
    # gradient: the centring does not change it (sum_k grad w_k = 0)
    out.sum().backward()
    g = logits.grad.clone()
    logits.grad = None
    (logits.log_softmax(-1).exp() * c.float()).sum().backward()
    torch.testing.assert_close(g, logits.grad, rtol=1e-4, atol=1e-4)
