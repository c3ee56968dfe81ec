"""``modules/sigma_points.py`` and ``SigmaPointKernel``'s helpers against closed forms.

Written for the mutation check (docs/results/mutation/): dtypes and devices that are asked for
are the ones returned (the ``meta`` device stands in for an accelerator on a CPU-only machine),
and the thesis's interval and the cell entropy have their formulas.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_tg.modules.adversary import SigmaPointKernel
from torchrl_tg.modules.sigma_points import (
    SIGMA_POINT_SPACING,
    cell_edges,
    log_nominal_cell_probs,
    log_standard_normal_interval_mass,
    nominal_cell_probs,
    sample_truncated_normal_in_cell,
    sigma_point_offsets,
    thesis_epsilon,
    thesis_log_nominal_prob,
)


def test_sigma_point_offsets_are_computed_in_float64():
    std = 0.0123
    out = sigma_point_offsets(7, std)
    expected = torch.tensor([n * std * math.sqrt(2.0 * math.log(2.0)) for n in range(-3, 4)],
                            dtype=torch.float64)
    assert out.dtype == torch.float64
    torch.testing.assert_close(out, expected, rtol=1e-15, atol=0.0)
    assert sigma_point_offsets(7, std, dtype=torch.float32).dtype == torch.float32


@pytest.mark.parametrize("fn", [sigma_point_offsets, nominal_cell_probs, log_nominal_cell_probs])
def test_tables_are_made_on_the_device_asked_for(fn):
    assert fn(5, 0.1, device="meta").device.type == "meta"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_nominal_cell_probs_dtype_and_values(dtype):
    p = nominal_cell_probs(5, 0.3, dtype=dtype)
    assert p.dtype == dtype
    lo, hi = cell_edges(5, 1.0)
    phi = lambda x: 0.5 * math.erfc(-x / math.sqrt(2.0))  # noqa: E731
    expected = torch.tensor([phi(float(b)) - phi(float(a)) for a, b in zip(lo, hi)], dtype=dtype)
    torch.testing.assert_close(p, expected)


def test_thesis_epsilon_is_a_quarter_of_the_spacing():
    assert thesis_epsilon(0.2) == pytest.approx(0.2 * math.sqrt(2.0 * math.log(2.0)) / 4.0, rel=1e-15)
    assert thesis_epsilon(0.2) == pytest.approx(0.2 * SIGMA_POINT_SPACING / 4.0, rel=1e-15)


def test_thesis_log_nominal_prob_is_computed_in_float64():
    std = 0.05
    noise = torch.tensor([0.0123456, -0.0712345, 0.1], dtype=torch.float32)
    out = thesis_log_nominal_prob(noise, std)
    assert out.dtype == torch.float64
    x = noise.double() / std
    e = SIGMA_POINT_SPACING / 4.0
    torch.testing.assert_close(out, log_standard_normal_interval_mass(x - e, x + e), rtol=1e-13, atol=0.0)


def _kernel(dtype, ratio_mode="exact", k=5, std=0.1):
    logits = torch.randn(3, 2, k, dtype=dtype)
    return SigmaPointKernel(logits, log_nominal_cell_probs(k, std, dtype=dtype), std=std,
                            ratio_mode=ratio_mode)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cell_entropy_closed_form(dtype):
    kernel = _kernel(dtype)
    w = kernel.logits.double().softmax(-1)
    ent = kernel.entropy()
    assert ent.shape == (3, 2) and ent.dtype == dtype
    torch.testing.assert_close(ent, (-(w * w.log()).sum(-1)).to(dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("ratio_mode", ["exact", "thesis"])
def test_cell_noise_dtype_and_cells(dtype, ratio_mode):
    kernel = _kernel(dtype, ratio_mode)
    u = torch.rand(3, 2, dtype=torch.float64)
    out = kernel.cell_noise(u)
    assert out.shape == (3, 2, 5) and out.dtype == dtype
    if ratio_mode == "thesis":
        torch.testing.assert_close(out, sigma_point_offsets(5, 0.1, dtype=dtype).expand(3, 2, 5))
    else:
        assert torch.equal(kernel.cells(out), torch.arange(5).expand(3, 2, 5))
        # a float32 uniform is widened before the inverse CDF: the same draws as from its float64 value
        assert torch.equal(kernel.cell_noise(u.float()), kernel.cell_noise(u.float().double()))


def test_truncated_normal_draws_default_to_the_default_dtype():
    cells = torch.tensor([0, 1, 2, 2, 0])
    out = sample_truncated_normal_in_cell(cells, 3, 0.1, generator=torch.Generator().manual_seed(1))
    ref = sample_truncated_normal_in_cell(cells, 3, 0.1, generator=torch.Generator().manual_seed(1),
                                          dtype=torch.get_default_dtype())
    assert out.dtype == torch.get_default_dtype() and torch.equal(out, ref)


def test_truncated_normal_draws_use_float64_uniforms_from_the_generator():
    cells = torch.tensor([0, 1, 2, 2, 0, 1])
    u = torch.rand(cells.shape, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    torch.manual_seed(123)  # the global generator must not matter
    out = sample_truncated_normal_in_cell(cells, 3, 0.1, generator=torch.Generator().manual_seed(4))
    assert torch.equal(out, sample_truncated_normal_in_cell(cells, 3, 0.1, uniform=u))


# --- fourth run: the cell boundaries' and edges' dtype


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cell_boundaries_and_edges_computed_in_float64_then_cast(dtype):
    """``cell_boundaries``: the midpoints ``(n + 1/2) std sqrt(2 ln 2)`` computed in float64 (the
    float32 arithmetic of a default-dtype ``arange`` differs) and cast to ``dtype``; ``cell_edges``
    in the same dtype, with the infinite outer edges."""
    from torchrl_tg.modules.sigma_points import SIGMA_POINT_SPACING, cell_boundaries, cell_edges

    ref = ((torch.arange(-4, 4, dtype=torch.float64) + 0.5) * (0.1 * SIGMA_POINT_SPACING)).to(dtype)
    got = cell_boundaries(9, 0.1, dtype=dtype)
    assert got.dtype == dtype and torch.equal(got, ref)
    lo, hi = cell_edges(9, 0.1, dtype=dtype)
    assert lo.dtype == hi.dtype == dtype
    assert torch.equal(lo[1:], ref) and torch.equal(hi[:-1], ref)
    assert lo[0] == -math.inf and hi[-1] == math.inf
    assert cell_boundaries(9, 0.1).dtype == torch.float64


# --- fifth run: the rest of the module (cell_edges .. thesis_log_nominal_prob)


@pytest.fixture
def float64_default():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def test_cell_edges_are_in_the_dtype_asked_for_under_a_float64_default(float64_default):
    """The infinite outer edges are made in ``dtype``, not the default dtype (``torch.cat`` would
    promote the finite ones to float64)."""
    lo, hi = cell_edges(5, 0.1, dtype=torch.float32)
    assert lo.dtype == hi.dtype == torch.float32


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_log_nominal_cell_probs_in_the_dtype_asked_for(dtype):
    lp = log_nominal_cell_probs(7, 0.2, dtype=dtype)
    assert lp.dtype == dtype
    torch.testing.assert_close(lp, log_nominal_cell_probs(7, 0.2).to(dtype), rtol=0.0, atol=0.0)


def test_interval_mass_is_bitwise_symmetric():
    """``log P(lower < Z < upper) = log P(-upper < Z < -lower)``, bit for bit: an interval above zero
    is computed as its mirror image below zero (``lower + upper > 0``), including intervals whose
    midpoint lies in ``(0, 1/2]``."""
    g = torch.Generator().manual_seed(0)
    lower = torch.rand(2000, generator=g, dtype=torch.float64) * 6.0 - 3.0
    upper = lower + torch.rand(2000, generator=g, dtype=torch.float64) * 2.0
    mid = (lower + upper) / 2
    assert ((mid > 0) & (mid <= 0.5)).sum() > 100
    assert torch.equal(log_standard_normal_interval_mass(lower, upper),
                       log_standard_normal_interval_mass(-upper, -lower))


def test_boundary_values_belong_to_the_lower_cell():
    from torchrl_tg.modules.sigma_points import cell_boundaries, cell_index

    b = cell_boundaries(9, 0.1)
    assert torch.equal(cell_index(b, 9, 0.1), torch.arange(8))
    assert torch.equal(cell_index(torch.nextafter(b, torch.full_like(b, math.inf)), 9, 0.1), torch.arange(1, 9))


def test_tables_follow_the_inputs_device_not_the_default_device():
    """``cell_index`` and the in-cell draw of CPU inputs build their tables on the inputs' device
    (the CPU), also under another default device (``meta`` here; an accelerator in use)."""
    from torchrl_tg.modules.sigma_points import cell_index

    k, std = 13, 0.0371  # not used elsewhere: the lru_cache holds no table for them
    noise = torch.tensor([-0.05, 0.0, 0.011, 0.2])
    cells = torch.tensor([0, 6, 7, 12])
    u = torch.rand(4, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    ref_index = cell_index(noise, k, std + 1e-9)
    ref_draw = sample_truncated_normal_in_cell(cells, k, std + 1e-9, uniform=u)
    with torch.device("meta"):
        idx = cell_index(noise, k, std)
        draw = sample_truncated_normal_in_cell(cells, k, std, uniform=u)
        draw_g = sample_truncated_normal_in_cell(cells, k, std, generator=torch.Generator().manual_seed(3))
    assert idx.device.type == draw.device.type == draw_g.device.type == "cpu"
    assert torch.equal(idx, ref_index)
    torch.testing.assert_close(draw, ref_draw, rtol=1e-6, atol=0.0)
    torch.testing.assert_close(draw_g, draw, rtol=0.0, atol=0.0)


def test_gaussian_log_density_closed_form_in_float64():
    from torchrl_tg.modules.sigma_points import gaussian_log_density

    noise = torch.tensor([0.0123457, -0.3, 0.0], dtype=torch.float32)
    std = 0.07
    out = gaussian_log_density(noise, std)
    assert out.dtype == torch.float64
    expected = [-0.5 * (float(v) / std) ** 2 - 0.5 * math.log(2.0 * math.pi) - math.log(std) for v in noise.double()]
    torch.testing.assert_close(out, torch.tensor(expected, dtype=torch.float64), rtol=1e-14, atol=0.0)


@pytest.mark.parametrize("std", [0.5, 2.0])
def test_far_tail_draw_is_the_truncated_exponential_inverse_cdf(std):
    """Where a cell's mass underflows, its draw is the exponential tail approximation: on the mirror
    image ``[a, b]`` below zero (``b < -37``), ``b - x`` is ``Exp(|b|)`` truncated to ``b - a``, so
    ``P(b - X <= b - x) = (1 - exp(-|b| (b - x))) / (1 - exp(-|b| (b - a)))`` is the uniform
    (mirrored for the cells above zero); the outer cells are untruncated. Every cell the table marks
    as underflowing is checked (at K = 81: the cells beyond ~37 std, since the tables' lower-tail
    CDF no longer takes torch's ``ndtr`` there, which returned 0 from about -8.3 on)."""
    from torchrl_tg.modules.sigma_points import _cell_tables, cell_index

    k = 81
    t = _cell_tables(k, std, "cpu")
    assert t.any_underflow
    u = torch.tensor([0.05, 0.3, 0.5, 0.77, 0.95], dtype=torch.float64)
    far = torch.nonzero(t.tail_cdf_hi <= 1e-300).flatten().tolist()
    assert {0, 1, k - 2, k - 1} <= set(far) and len(far) > 10
    for cell in far:
        cells = torch.full((5,), cell)
        x = sample_truncated_normal_in_cell(cells, k, std, uniform=u, dtype=torch.float64)
        assert torch.equal(cell_index(x, k, std), cells)
        mirror = x / std if cell < k // 2 else -x / std
        a, b = t.tail_lo[cell], t.tail_hi[cell]
        rate = -b
        p = -torch.expm1(-rate * (b - mirror)) / (-torch.expm1(-rate * (b - a)) if torch.isfinite(a) else 1.0)
        torch.testing.assert_close(p, u, rtol=1e-6, atol=1e-9)


def test_draws_in_a_table_with_underflowing_cells_are_the_usual_ones_elsewhere():
    """A table with far-tail cells (K = 81) draws its central cells as a small table (K = 9) draws
    the same cells: the exponential branch is only for the cells whose mass underflows."""
    u = torch.rand(35, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    small = torch.arange(1, 8).repeat(5)  # the bounded cells (the outer ones of K = 9 are not)
    big = small + 36
    for dtype in (torch.float32, torch.float64):
        x_big = sample_truncated_normal_in_cell(big, 81, 0.1, uniform=u, dtype=dtype)
        x_small = sample_truncated_normal_in_cell(small, 9, 0.1, uniform=u, dtype=dtype)
        assert torch.equal(x_big, x_small)


def test_select_cells_cpu_is_the_first_cell_whose_cdf_reaches_the_uniform():
    import numpy as np

    from torchrl_tg.modules.sigma_points import select_cells_cpu

    cdf = np.array([0.25, 0.5, 0.75, 1.0])
    # reaches: cdf >= u, not cdf > u
    assert np.array_equal(select_cells_cpu(np.tile(cdf, (4, 1)), np.array([0.5, 0.0, 1.0, 0.6]), 4), [1, 0, 3, 2])
    g = np.random.default_rng(0)
    w = g.random((2, 3, 5, 4))
    cdf = np.cumsum(w, -1)
    u = g.random((2, 3, 5))
    got = select_cells_cpu(cdf, u, 4)
    ref = (torch.from_numpy(cdf) < torch.from_numpy(u * cdf[..., -1])[..., None]).sum(-1).clamp(max=3)
    assert got.shape == (2, 3, 5) and np.array_equal(got, ref.numpy())


def test_public_draw_takes_the_numpy_path_exactly_where_it_applies(monkeypatch):
    """On the CPU, for a float32/float64 output and a table without underflowing cells, the draw
    takes the NumPy path (the speed of adversarial collection); otherwise the torch path."""
    from torchrl_tg.modules import sigma_points

    calls = []
    real = sigma_points._truncated_normal_in_cell_cpu

    def spy(*args, **kwargs):
        calls.append(args[-1])
        return real(*args, **kwargs)

    monkeypatch.setattr(sigma_points, "_truncated_normal_in_cell_cpu", spy)
    cells = torch.tensor([0, 2, 4])
    for dtype in (torch.float32, torch.float64):
        sample_truncated_normal_in_cell(cells, 5, 0.1, dtype=dtype, generator=torch.Generator().manual_seed(0))
    assert calls == [torch.float32, torch.float64]
    sample_truncated_normal_in_cell(cells, 5, 0.1, dtype=torch.float16, generator=torch.Generator().manual_seed(0))
    sample_truncated_normal_in_cell(cells, 81, 0.1, dtype=torch.float32, generator=torch.Generator().manual_seed(0))
    assert calls == [torch.float32, torch.float64]
