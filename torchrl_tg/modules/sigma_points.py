"""Sigma points, their cells, and the Gaussian maths the transition adversary is built on.

The thesis (section 4.3, Eq. 4.2) discretises a zero-mean Gaussian noise of standard deviation
``std`` into ``K`` (odd) *sigma points*

.. math:: \\xi_n = n \\cdot \\mathrm{std} \\cdot \\sqrt{2 \\ln 2}, \\qquad n = -(K-1)/2, \\dots, (K-1)/2.

Here the real line is cut into ``K`` *cells*, one per sigma point, with boundaries at the midpoints
between neighbouring sigma points; the two outer cells are unbounded. The cell of a noise value is
therefore the index of its nearest sigma point. The nominal probability of a cell is the Gaussian
mass on it.

All functions are pure tensor functions. Probabilities are computed in ``float64`` with
``torch.special.ndtr`` / ``log_ndtr`` / ``ndtri``, always on the side of the distribution that
keeps the computed masses away from ``1 - tiny`` cancellation, so they stay accurate far in the tails
(below ``-5`` the lower-tail CDF is ``exp(log_ndtr)``: :func:`_lower_tail_cdf`).

Examples:
    >>> import torch
    >>> from torchrl_tg.modules.sigma_points import (
    ...     sigma_point_offsets, nominal_cell_probs, cell_index)
    >>> sigma_point_offsets(5, std=1.0)
    tensor([-2.3548, -1.1774,  0.0000,  1.1774,  2.3548], dtype=torch.float64)
    >>> round(float(nominal_cell_probs(9, std=0.01).sum()), 12)
    1.0
    >>> cell_index(torch.tensor([-1.0, 0.0, 0.006, 1.0]), 9, std=0.01)
    tensor([0, 4, 5, 8])
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
import torch

__all__ = [
    "SIGMA_POINT_SPACING",
    "validate_sigma_point_args",
    "sigma_point_offsets",
    "cell_boundaries",
    "cell_edges",
    "log_nominal_cell_probs",
    "nominal_cell_probs",
    "cell_index",
    "log_standard_normal_interval_mass",
    "gaussian_log_density",
    "sample_truncated_normal_in_cell",
    "select_cells_cpu",
    "thesis_epsilon",
    "thesis_log_nominal_prob",
]

#: Spacing between neighbouring sigma points in units of ``std``: sqrt(2 ln 2) (the half width at
#: half maximum of a unit Gaussian).
SIGMA_POINT_SPACING: float = math.sqrt(2.0 * math.log(2.0))

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def validate_sigma_point_args(num_sigma_points: int, std: float) -> tuple[int, float]:
    """Checks ``num_sigma_points`` (odd integer >= 3) and ``std`` (finite, > 0).

    Args:
        num_sigma_points (int): the number of sigma points ``K``.
        std (float): the standard deviation of the nominal Gaussian noise.

    Returns:
        ``(K, std)`` as ``(int, float)``.

    Raises:
        ValueError: naming the offending argument.

    Examples:
        >>> validate_sigma_point_args(9, 0.01)
        (9, 0.01)
        >>> validate_sigma_point_args(8, 0.01)
        Traceback (most recent call last):
        ...
        ValueError: num_sigma_points must be an odd integer >= 3, got 8.
    """
    if (
        isinstance(num_sigma_points, bool)
        or not isinstance(num_sigma_points, int)
        or num_sigma_points < 3
        or num_sigma_points % 2 == 0
    ):
        raise ValueError(f"num_sigma_points must be an odd integer >= 3, got {num_sigma_points!r}.")
    try:
        std_f = float(std)
    except (TypeError, ValueError):
        raise ValueError(f"std must be a finite number > 0, got {std!r}.") from None
    if isinstance(std, bool) or not math.isfinite(std_f) or std_f <= 0.0:
        raise ValueError(f"std must be a finite number > 0, got {std!r}.")
    return num_sigma_points, std_f


def _half(num_sigma_points: int) -> int:
    return (num_sigma_points - 1) // 2


class _CellTables(NamedTuple):
    points: torch.Tensor  # [K] sigma points (float64, physical units)
    boundaries: torch.Tensor  # [K-1]
    lo: torch.Tensor  # [K] lower cell edges (physical)
    hi: torch.Tensor  # [K] upper cell edges (physical)
    sign: torch.Tensor  # [K] +1 for cells at or below zero, -1 for mirrored (upper) cells
    tail_lo: torch.Tensor  # [K] standardised edges of the cell's lower-tail mirror image
    tail_hi: torch.Tensor
    tail_cdf_lo: torch.Tensor  # [K] Phi(tail_lo), Phi(tail_hi)
    tail_cdf_hi: torch.Tensor
    any_underflow: bool
    #: ``[7, K]`` float64 numpy: tail_lo, tail_hi, tail_cdf_lo, tail_cdf_hi - tail_cdf_lo,
    #: sign * std, lo, hi (one gather per draw on the CPU path of
    #: :func:`sample_truncated_normal_in_cell`, each row of the gather contiguous; the difference
    #: and the signed std are the torch path's own values, computed once: ``sign`` is +-1, so
    #: ``(x * sign) * std == x * (sign * std)``)
    stacked: np.ndarray


#: below this standardised value the lower-tail CDF is taken as ``exp(log_ndtr(x))``
_NDTR_ACCURATE_FROM = -5.0


def _lower_tail_cdf(x: torch.Tensor) -> torch.Tensor:
    """``Phi(x)`` in float64, accurate to rounding on the whole lower tail.

    torch 2.13's CPU ``ndtr`` loses relative accuracy below about ``-5`` (``ndtr(-8)`` is 1.8% low,
    and it is 0 from about ``-8.3`` on, where ``Phi`` is still ~1e-17), while ``log_ndtr`` stays
    accurate; at and above ``-5`` ``ndtr`` is within ~4e-11 relative, and it is kept there so that
    the tables of ``K <= 9`` cells (outer edges at ``-4.12``) keep their bits.

    Examples:
        >>> import math, torch
        >>> x = torch.tensor([-9.0, -8.0, -6.0, -1.0], dtype=torch.float64)
        >>> exact = torch.tensor([0.5 * math.erfc(-v / math.sqrt(2)) for v in x.tolist()], dtype=torch.float64)
        >>> bool(((_lower_tail_cdf(x) - exact).abs() / exact < 1e-13).all())
        True
    """
    return torch.where(x < _NDTR_ACCURATE_FROM, torch.special.log_ndtr(x).exp(), torch.special.ndtr(x))


@functools.lru_cache(maxsize=64)
def _cell_tables(num_sigma_points: int, std: float, device: str) -> _CellTables:
    """Per-(K, std, device) constants; arguments are validated here once."""
    num_sigma_points, std = validate_sigma_point_args(num_sigma_points, std)
    h = _half(num_sigma_points)
    n = torch.arange(-h, h + 1, dtype=torch.float64, device=device)
    points = n * (std * SIGMA_POINT_SPACING)
    boundaries = (n[:-1] + 0.5) * (std * SIGMA_POINT_SPACING)
    inf = torch.full((1,), math.inf, dtype=torch.float64, device=device)
    lo, hi = torch.cat([-inf, boundaries]), torch.cat([boundaries, inf])
    std_lo, std_hi = lo / std, hi / std
    upper = n > 0
    tail_lo = torch.where(upper, -std_hi, std_lo)
    tail_hi = torch.where(upper, -std_lo, std_hi)
    tail_cdf_lo, tail_cdf_hi = _lower_tail_cdf(tail_lo), _lower_tail_cdf(tail_hi)
    sign = torch.where(upper, -1.0, 1.0).to(torch.float64)
    return _CellTables(
        points,
        boundaries,
        lo,
        hi,
        sign,
        tail_lo,
        tail_hi,
        tail_cdf_lo,
        tail_cdf_hi,
        bool((tail_cdf_hi <= 1e-300).any()),
        torch.stack([tail_lo, tail_hi, tail_cdf_lo, tail_cdf_hi - tail_cdf_lo, sign * std, lo, hi]).cpu().numpy(),
    )


def sigma_point_offsets(
    num_sigma_points: int,
    std: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The ``K`` sigma points ``n * std * sqrt(2 ln 2)``, ``n = -(K-1)/2 .. (K-1)/2`` (Eq. 4.2).

    Args:
        num_sigma_points (int): ``K``, odd and >= 3.
        std (float): the nominal noise standard deviation.

    Keyword Args:
        dtype (torch.dtype): output dtype. Defaults to ``torch.float64``.
        device: output device.

    Returns:
        A tensor of shape ``[K]``, increasing.

    Examples:
        >>> sigma_point_offsets(3, std=2.0)
        tensor([-2.3548,  0.0000,  2.3548], dtype=torch.float64)
    """
    num_sigma_points, std = validate_sigma_point_args(num_sigma_points, std)
    h = _half(num_sigma_points)
    n = torch.arange(-h, h + 1, dtype=torch.float64, device=device)
    return (n * (std * SIGMA_POINT_SPACING)).to(dtype)


def cell_boundaries(
    num_sigma_points: int,
    std: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The ``K - 1`` finite cell boundaries: midpoints between neighbouring sigma points.

    Cell ``k`` is ``(boundaries[k-1], boundaries[k]]`` with ``boundaries[-1] = -inf`` and
    ``boundaries[K-1] = +inf``.

    Examples:
        >>> cell_boundaries(3, std=1.0)
        tensor([-0.5887,  0.5887], dtype=torch.float64)
    """
    num_sigma_points, std = validate_sigma_point_args(num_sigma_points, std)
    h = _half(num_sigma_points)
    n = torch.arange(-h, h, dtype=torch.float64, device=device) + 0.5
    return (n * (std * SIGMA_POINT_SPACING)).to(dtype)


def cell_edges(
    num_sigma_points: int,
    std: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lower and upper edges of the ``K`` cells (``-inf`` / ``+inf`` for the outer cells).

    Returns:
        ``(lower, upper)``, each of shape ``[K]``.

    Examples:
        >>> lo, hi = cell_edges(3, std=1.0)
        >>> lo
        tensor([   -inf, -0.5887,  0.5887], dtype=torch.float64)
        >>> hi
        tensor([-0.5887,  0.5887,     inf], dtype=torch.float64)
    """
    b = cell_boundaries(num_sigma_points, std, dtype=dtype, device=device)
    inf = torch.full((1,), math.inf, dtype=dtype, device=device)
    return torch.cat([-inf, b]), torch.cat([b, inf])


def log_standard_normal_interval_mass(lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """``log(Phi(upper) - Phi(lower))`` for a standard normal, accurate in both tails.

    The mass is computed on the side of zero where both CDF values are small (for an interval
    above zero, ``Phi(-lower) - Phi(-upper)``), in log space:
    ``log Phi(b) + log1p(-exp(log Phi(a) - log Phi(b)))``. Inputs are promoted to ``float64``.

    Args:
        lower (Tensor): lower ends (may be ``-inf``).
        upper (Tensor): upper ends, ``upper >= lower`` elementwise (may be ``+inf``).

    Returns:
        A ``float64`` tensor of the broadcast shape; ``-inf`` for empty intervals.

    Examples:
        >>> import torch
        >>> a = torch.tensor([-float("inf"), 30.0])
        >>> b = torch.tensor([float("inf"), 31.0])
        >>> out = log_standard_normal_interval_mass(a, b)
        >>> float(out[0]) == 0.0, round(float(out[1]), 4)
        (True, -454.3212)
    """
    lower = torch.as_tensor(lower).to(torch.float64)
    upper = torch.as_tensor(upper).to(torch.float64)
    lower, upper = torch.broadcast_tensors(lower, upper)
    # mirror intervals lying (mostly) above zero so that both ends are in the lower tail
    flip = (lower + upper) > 0
    a = torch.where(flip, -upper, lower)
    b = torch.where(flip, -lower, upper)
    log_b = torch.special.log_ndtr(b)
    log_a = torch.special.log_ndtr(a)
    diff = (log_a - log_b).clamp(max=0.0)
    # log1p(-exp(d)) computed stably (d <= 0)
    log1mexp = torch.where(
        diff > -math.log(2.0),
        torch.log(-torch.expm1(diff)),
        torch.log1p(-torch.exp(diff)),
    )
    return log_b + log1mexp


def log_nominal_cell_probs(
    num_sigma_points: int,
    std: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Log nominal cell probabilities ``log P_nom(k)``: Gaussian mass of each cell.

    They do not depend on ``std`` (the cells scale with it); ``std`` is validated only.

    Examples:
        >>> log_nominal_cell_probs(3, std=1.0).exp()
        tensor([0.2780, 0.4439, 0.2780], dtype=torch.float64)
    """
    lo, hi = cell_edges(num_sigma_points, 1.0, device=device)
    validate_sigma_point_args(num_sigma_points, std)
    return log_standard_normal_interval_mass(lo, hi).to(dtype)


def nominal_cell_probs(
    num_sigma_points: int,
    std: float,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Nominal cell probabilities ``P_nom(k)`` (they sum to one).

    Examples:
        >>> p = nominal_cell_probs(9, std=0.1)
        >>> p.shape, bool(torch.allclose(p, p.flip(0)))
        (torch.Size([9]), True)
    """
    return log_nominal_cell_probs(num_sigma_points, std, device=device).exp().to(dtype)


def cell_index(noise: torch.Tensor, num_sigma_points: int, std: float) -> torch.Tensor:
    """The cell (= nearest sigma point) of each noise value, as an int64 index in ``[0, K)``.

    Values exactly on a boundary belong to the lower cell.

    Args:
        noise (Tensor): noise values, any shape.
        num_sigma_points (int): ``K``.
        std (float): the nominal noise standard deviation.

    Examples:
        >>> cell_index(torch.tensor([[-0.3, 0.2], [5.0, -5.0]]), 3, std=1.0)
        tensor([[1, 1],
                [2, 0]])
    """
    b = _cell_tables(num_sigma_points, float(std), str(noise.device)).boundaries
    return torch.searchsorted(b, noise.to(torch.float64).contiguous(), right=False)


def gaussian_log_density(noise: torch.Tensor, std: float) -> torch.Tensor:
    """``log N(noise; 0, std^2)`` in ``float64``.

    Examples:
        >>> round(float(gaussian_log_density(torch.tensor(0.0), 1.0)), 6)
        -0.918939
    """
    x = noise.to(torch.float64) / std
    return -0.5 * x * x - _LOG_SQRT_2PI - math.log(std)


def sample_truncated_normal_in_cell(
    cell: torch.Tensor,
    num_sigma_points: int,
    std: float,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    uniform: torch.Tensor | None = None,
) -> torch.Tensor:
    """Samples ``N(0, std^2)`` truncated to the given cells, by inverse CDF in ``float64``.

    For a cell below zero the draw is ``ndtri(Phi(a) + u (Phi(b) - Phi(a)))``; for a cell above
    zero the mirrored form on the upper tail (``-ndtri(...)`` of ``Phi(-b), Phi(-a)``) is used, so
    far-tail cells keep their resolution. Where the cell's mass underflows even in ``float64``
    (beyond ~37 std) the exponential tail approximation ``a + Exp(a)`` truncated to the cell is used.
    Draws are then kept inside their cell ``(lower, upper]`` in the output dtype, so
    :func:`cell_index` of a draw is its cell.

    Args:
        cell (Tensor): int64 cell indices in ``[0, K)``, any shape.
        num_sigma_points (int): ``K``.
        std (float): the nominal noise standard deviation.

    Keyword Args:
        generator (torch.Generator, optional): source of randomness.
        dtype (torch.dtype, optional): output dtype. Defaults to ``torch.get_default_dtype()``.
        uniform (Tensor, optional): the ``float64`` uniforms of the inverse CDF, ``cell``'s shape,
            drawn by the caller (a seed group draws each seed's from its own generator); default:
            ``torch.rand(cell.shape, generator=generator, dtype=torch.float64)``.

    Returns:
        Noise values of ``cell``'s shape, each inside its cell.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> cells = torch.tensor([0, 4, 8])
        >>> x = sample_truncated_normal_in_cell(cells, 9, std=0.01, generator=g)
        >>> bool((cell_index(x, 9, std=0.01) == cells).all())
        True
    """
    if dtype is None:
        dtype = torch.get_default_dtype()
    t = _cell_tables(num_sigma_points, float(std), str(cell.device))
    u = uniform if uniform is not None else torch.rand(cell.shape, generator=generator, dtype=torch.float64,
                                                       device=cell.device)
    if cell.device.type == "cpu" and not t.any_underflow and dtype in _NUMPY_DTYPES:
        return _truncated_normal_in_cell_cpu(cell, u, t, float(std), dtype)
    return _truncated_normal_in_cell_torch(cell, u, t, float(std), dtype)


def _truncated_normal_in_cell_torch(cell: torch.Tensor, u: torch.Tensor, t: _CellTables, std: float,
                                    dtype: torch.dtype) -> torch.Tensor:
    """The torch path of :func:`sample_truncated_normal_in_cell` (any device, far tails included)."""
    # every cell is mapped to its mirror image on the lower tail, [a, b] with b <= spacing / 2
    a, b = t.tail_lo[cell], t.tail_hi[cell]
    cdf_a, cdf_b = t.tail_cdf_lo[cell], t.tail_cdf_hi[cell]
    x = torch.special.ndtri(cdf_a + u * (cdf_b - cdf_a))
    if t.any_underflow:
        # far tail: the cell's mass underflowed. There the density decays like exp(-|b| (b - x)),
        # i.e. x = b - Exp(|b|), truncated to [a, b].
        underflow = cdf_b <= 1e-300
        rate = (-b).clamp(min=1e-12)
        width = (b - a).clamp(max=1e300)
        e = -torch.log1p(-u * (-torch.expm1(-rate * width))) / rate
        x = torch.where(underflow, b - e, x)
    x = torch.maximum(torch.minimum(x, b), a) * t.sign[cell] * std
    # Keep every draw inside its cell (lo, hi] *after* scaling and casting, as cell_index sees it:
    # rounding can otherwise put a draw on, or one ulp past, a boundary.
    lo_phys, hi_phys = t.lo[cell], t.hi[cell]
    out = x.to(dtype)
    below = out.to(torch.float64) <= lo_phys
    out = torch.where(below, torch.nextafter(out, torch.full_like(out, math.inf)), out)
    above = out.to(torch.float64) > hi_phys
    out = torch.where(above, torch.nextafter(out, torch.full_like(out, -math.inf)), out)
    return out


_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


def select_cells_cpu(cdf: np.ndarray, uniform: np.ndarray, num_sigma_points: int) -> np.ndarray:
    """The cell of each draw from the cells' cumulative weights ``cdf`` ``[*B, K]`` and one uniform
    per draw ``[*B]``: the first cell whose ``cdf`` reaches ``uniform * cdf[..., -1]`` (NumPy; the
    product and the comparisons are exact IEEE operations, so it equals the torch form
    ``(cdf < u[..., None]).sum(-1).clamp(max=K - 1)`` bit for bit).

    Examples:
        >>> import numpy as np
        >>> select_cells_cpu(np.array([[0.25, 0.5, 1.0]]), np.array([0.6]), 3)
        array([2])
    """
    u = uniform * cdf[..., -1]
    cells = (cdf < u[..., None]).sum(-1)
    return np.minimum(cells, num_sigma_points - 1, out=cells)


def _truncated_normal_in_cell_cpu(cell: torch.Tensor | np.ndarray, u: torch.Tensor, t: _CellTables, std: float,
                                  dtype: torch.dtype) -> torch.Tensor:
    """:func:`sample_truncated_normal_in_cell` on the CPU, without the far-tail branch.

    Why: the draw is ~20 elementwise operations on a few dozen numbers per collected step, where
    each torch call costs several microseconds of dispatch and NumPy's about one. Every operation
    is the torch path's, in its order, each correctly rounded in IEEE float64 (subtraction,
    multiplication, addition, min/max, the cast, ``nextafter``) or torch's own (``ndtri``), so the
    draws are bitwise the torch path's (``tests/test_adversary.py``).
    """
    a, b, cdf_a, width, signed_std, lo, hi = t.stacked[:, cell if isinstance(cell, np.ndarray) else cell.numpy()]
    p = u.numpy() * width
    p += cdf_a  # cdf_a + u * width (IEEE addition commutes)
    x = torch.special.ndtri(torch.from_numpy(p)).numpy()
    np.minimum(x, b, out=x)
    np.maximum(x, a, out=x)
    x *= signed_std
    np_dtype = _NUMPY_DTYPES[dtype]
    out = x.astype(np_dtype)
    wide = out.astype(np.float64) if np_dtype is not np.float64 else out
    if ((wide <= lo) | (wide > hi)).any():  # rare: rounding put a draw on or past a cell edge
        below = wide <= lo
        if below.any():  # on the cell's lower edge: one ulp up
            out = np.where(below, np.nextafter(out, np_dtype(np.inf)), out)
            wide = out.astype(np.float64)
        above = wide > hi
        if above.any():
            out = np.where(above, np.nextafter(out, np_dtype(-np.inf)), out)
    return torch.from_numpy(np.ascontiguousarray(out))


def thesis_epsilon(std: float) -> float:
    """Half width ``eps = std * sqrt(2 ln 2) / 4`` of the thesis's nominal-probability interval.

    Examples:
        >>> round(thesis_epsilon(1.0), 6)
        0.294353
    """
    return float(std) * SIGMA_POINT_SPACING / 4.0


def thesis_log_nominal_prob(noise: torch.Tensor, std: float) -> torch.Tensor:
    """The thesis's nominal "probability" of a noise value: ``log`` of the Gaussian mass on
    ``[noise - eps, noise + eps]``, ``eps = std * sqrt(2 ln 2) / 4`` (section 4.3).

    Returned in ``float64``.

    Examples:
        >>> round(float(thesis_log_nominal_prob(torch.tensor(0.0), 1.0).exp()), 6)
        0.231511
    """
    x = noise.to(torch.float64) / std
    e = SIGMA_POINT_SPACING / 4.0
    return log_standard_normal_interval_mass(x - e, x + e)
