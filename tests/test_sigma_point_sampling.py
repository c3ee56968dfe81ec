"""The CPU path of the in-cell draw is bitwise the torch path it stands in for.

:func:`~torchrl_tg.modules.sigma_points.sample_truncated_normal_in_cell` draws on the CPU with NumPy
(every step of adversarial collection calls it); its torch path is the reference (any device, far
tails). Same cells, same uniforms: the same bits, over cell counts, standard deviations, output
dtypes, uniforms at the ends of ``[0, 1)`` and expanded (stride-0) inputs.
"""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.modules.sigma_points import (
    _cell_tables,
    _truncated_normal_in_cell_cpu,
    _truncated_normal_in_cell_torch,
    cell_index,
    sample_truncated_normal_in_cell,
)


@pytest.mark.parametrize("k", [3, 9, 15])
@pytest.mark.parametrize("std", [1e-4, 0.01, 3.0])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cpu_draw_is_bitwise_the_torch_draw(k, std, dtype):
    g = torch.Generator().manual_seed(k)
    cells = torch.randint(0, k, (4000,), generator=g)
    u = torch.rand(4000, generator=g, dtype=torch.float64)
    u[:k] = 0.0  # the ends of [0, 1) in every cell
    u[k : 2 * k] = torch.nextafter(torch.tensor(1.0, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64))
    cells[: 2 * k] = torch.arange(k).repeat(2)
    t = _cell_tables(k, std, "cpu")
    assert not t.any_underflow
    fast = _truncated_normal_in_cell_cpu(cells, u, t, std, dtype)
    ref = _truncated_normal_in_cell_torch(cells, u, t, std, dtype)
    assert fast.dtype == ref.dtype == dtype and fast.shape == ref.shape
    assert torch.equal(fast, ref)
    # each draw inside its cell (u = 0 exactly, probability 2**-53 per draw, can land an ulp below a
    # finite lower edge in float64 on both paths)
    inside = u > 0
    assert torch.equal(cell_index(fast, k, std)[inside], cells[inside])


def test_public_draw_takes_the_cpu_path_and_equals_the_reference_on_expanded_inputs():
    """``SigmaPointKernel.cell_noise`` passes expanded cells and uniforms; the result is the same."""
    k, std = 9, 0.01
    u = torch.rand(5, 6, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(1)).expand(5, 6, k)
    cells = torch.arange(k).expand(5, 6, k)
    got = sample_truncated_normal_in_cell(cells, k, std, dtype=torch.float32, uniform=u)
    ref = _truncated_normal_in_cell_torch(cells.contiguous(), u.contiguous(), _cell_tables(k, std, "cpu"), std,
                                          torch.float32)
    assert torch.equal(got, ref)


def test_far_tails_use_the_torch_path():
    """Where a cell's mass underflows in float64 (beyond ~37 std: the first K is 65, outer edges at
    +-37.1 std) the draw takes the torch path's exponential-tail branch and still lands in its cell.
    (Until the tables' lower-tail CDF was fixed, K = 17 "underflowed" at 9.4 std: torch's ``ndtr``
    returns 0 from about -8.3 on.)"""
    assert not _cell_tables(63, 1.0, "cpu").any_underflow
    k, std = 65, 1.0
    assert _cell_tables(k, std, "cpu").any_underflow
    cells = torch.tensor([0, 1, 32, 63, 64])
    x = sample_truncated_normal_in_cell(cells, k, std, generator=torch.Generator().manual_seed(0))
    assert torch.equal(cell_index(x, k, std), cells)


@pytest.mark.parametrize("k", [9, 11, 13, 15, 17, 21, 31, 63])
def test_cell_tables_tail_cdfs_are_the_closed_form_far_in_the_tail(k):
    """The in-cell sampler's ``Phi(tail_lo)``, ``Phi(tail_hi)`` against ``erfc`` (accurate to
    ~1e-15 relative on the lower tail): within 1e-12 relative below -5 std (``exp`` of a
    ``log_ndtr`` of ~-650 at -36 std: 2e-13), where torch's ``ndtr`` was 2.3e-6 off at -7, 1.8%
    at -8 (K = 15's outer edge is -8.2 std) and 0 below -8.3 (found by the mutation check,
    docs/results/mutation/); within ``ndtr``'s own 5e-11 above, where it is kept (K = 9's tables
    keep their bits)."""
    import math

    t = _cell_tables(k, 1.0, "cpu")
    for x, cdf in ((t.tail_lo, t.tail_cdf_lo), (t.tail_hi, t.tail_cdf_hi)):
        exact = torch.tensor([0.5 * math.erfc(-v / math.sqrt(2)) for v in x.tolist()], dtype=torch.float64)
        finite = exact > 0
        assert torch.equal(cdf[~finite], exact[~finite])  # Phi(-inf) = 0
        rel = (cdf[finite] - exact[finite]).abs() / exact[finite]
        far = x[finite] < -5
        assert bool((rel[far] < 1e-12).all()) and bool((rel[~far] < 5e-11).all())
        assert bool(far.any()) == (k >= 11)  # K = 11's outer edge: -5.3 std
        if k <= 9:
            assert torch.equal(cdf, torch.special.ndtr(x))


@pytest.mark.parametrize("scale", [0.01, 1.0, 30.0])
@pytest.mark.parametrize("batch", [(1,), (8,), (3, 2)])
def test_kernel_sample_cpu_path_is_bitwise_the_torch_path(scale, batch):
    """``SigmaPointKernel.sample_from_uniforms`` (what adversarial collection calls per step): cell
    choice and in-cell draw on NumPy equal the torch path for near-nominal and peaked logits."""
    from torchrl_tg.modules.adversary import SigmaPointKernel
    from torchrl_tg.modules.sigma_points import log_nominal_cell_probs

    k, std, d = 9, 0.01, 6
    nominal = log_nominal_cell_probs(k, std, dtype=torch.float32)
    g = torch.Generator().manual_seed(len(batch))
    for _ in range(200):
        kernel = SigmaPointKernel(torch.randn(*batch, d, k, generator=g) * scale + nominal, nominal, std=std)
        u = kernel.draw_uniforms(kernel.batch_shape, g)
        cdf = kernel.log_weights.exp().cumsum(-1)
        assert torch.equal(kernel.sample_from_uniforms(u), kernel._sample_from_uniforms_torch(cdf, u, kernel.batch_shape))
