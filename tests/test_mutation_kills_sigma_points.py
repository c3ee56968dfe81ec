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
