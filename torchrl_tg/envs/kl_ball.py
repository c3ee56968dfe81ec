"""DR over TG's uncertainty set: each episode's noise from a random kernel on the KL ball's edge.

The control for the transition-gradient adversary (issue 27, method 6). TG-PPO collects under a
sigma-point kernel ``p~_theta`` that stays within a KL budget of the nominal Gaussian noise
(``adversary.kl_target``, nats per step summed over the velocity dimensions). ``kl_ball`` draws
perturbations of the same size without the adversary's direction: at every episode start, each
env draws a state-independent kernel over the ``K`` sigma-point cells of every velocity dimension
``d`` (the cells of :mod:`torchrl_tg.modules.sigma_points`),

.. math:: l_d = \\log P_\\mathrm{nom} + c\\, z_d, \\qquad z_d \\sim N(0, I_K),

with one scale ``c >= 0`` per kernel such that ``sum_d KL(softmax(l_d) || P_nom) = kl_radius``.
Along the ray ``c z`` the KL is ``0`` at ``c = 0`` and increasing (its derivative is
``c sum_d Var_{w_d}(z_d)``), up to ``sum_d -log P_nom(argmax_k z_dk)`` as ``c -> inf``; ``c`` is
found by Newton steps kept inside a bisection bracket. Every step of the episode then draws its
noise from that kernel as the adversary's kernel draws: a cell from the weights, then the nominal
Gaussian truncated to the cell (:class:`~torchrl_tg.modules.SigmaPointKernel`'s
``draw_uniforms`` / ``sample_from_uniforms``), so the noise is an exact draw of a kernel whose KL
to the nominal density is ``kl_radius``.

Random numbers come from the env's noise generator, in this order: at a reset, ``D x K`` float64
normals (``z``); at a step, the kernel's ``D`` cell uniforms, then its ``D`` in-cell uniforms
(float64). :class:`~torchrl_tg.envs.NoisyVelocity` and
:class:`~torchrl_tg.collectors.VectorCollector` both draw through :class:`KLBall`, so the two stay
bitwise equal. The kernel's logits are stored as float32 (the adversary's dtype); their KL, computed
as :meth:`SigmaPointKernel.kl_to_nominal <torchrl_tg.modules.SigmaPointKernel.kl_to_nominal>`
does, is ``kl_radius`` to ~1e-8 (float32 rounding of the logits).

Examples:
    >>> import torch
    >>> from torchrl_tg.envs.kl_ball import KLBall
    >>> ball = KLBall(kl_radius=0.1, num_sigma_points=9, std=0.01)
    >>> g = torch.Generator().manual_seed(0)
    >>> logits = ball.draw_logits(g, (6,))  # one episode's kernel for 6 velocity dims
    >>> logits.shape, logits.dtype
    (torch.Size([6, 9]), torch.float32)
    >>> kernel = ball.kernel(logits)
    >>> abs(float(kernel.kl_to_nominal().sum()) - 0.1) < 1e-6
    True
    >>> kernel.sample(generator=g).shape  # one step's noise
    torch.Size([6])
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchrl_tg.modules.adversary import SigmaPointKernel
from torchrl_tg.modules.sigma_points import log_nominal_cell_probs, validate_sigma_point_args

__all__ = ["KLBall", "kl_ball_scale"]


@functools.lru_cache(maxsize=16)
def _nominal(num_sigma_points: int, std: float) -> tuple[torch.Tensor, np.ndarray]:
    """``log P_nom`` as float32 (the adversary's stored nominal logits) and as float64 numpy."""
    n64 = log_nominal_cell_probs(num_sigma_points, std)
    return n64.to(torch.float32), n64.numpy()


def _logsumexp(x: np.ndarray) -> np.ndarray:
    m = x.max(-1, keepdims=True)
    return m + np.log(np.exp(x - m).sum(-1, keepdims=True))


def _ray_kl(nominal: np.ndarray, z: np.ndarray, c: float) -> tuple[float, float]:
    """``sum_d KL(softmax(n + c z_d) || P_nom)`` and its derivative in ``c`` (float64)."""
    logits = nominal + c * z
    lse = _logsumexp(logits)
    w = np.exp(logits - lse)
    ratios = (logits - nominal) - (lse - _logsumexp(nominal))  # as SigmaPointKernel.log_cell_ratios
    mean_z = (w * z).sum(-1, keepdims=True)
    var_z = (w * (z - mean_z) ** 2).sum()
    return float((w * ratios).sum()), float(c * var_z)


def kl_ball_scale(nominal: np.ndarray, z: np.ndarray, kl_radius: float) -> float:
    """The ``c >= 0`` with ``sum_d KL(softmax(nominal + c z_d) || softmax(nominal)) = kl_radius``.

    Newton steps from the second-order guess ``sqrt(2 r / sum_d Var_P(z_d))``, each kept inside the
    bracket ``[lo, hi]`` (a bisection step otherwise), until the KL is within ``1e-13`` nats (relative
    ``1e-12``) or the bracket is float64-tight.

    Args:
        nominal: ``[K]`` float64 log nominal cell probabilities (normalised).
        z: ``[D, K]`` float64 directions.
        kl_radius: the target KL, ``>= 0``.

    Raises:
        ValueError: ``kl_radius`` is at or beyond the supremum ``sum_d -log P_nom(argmax_k z_dk)``
            of the KL along the ray.

    Examples:
        >>> import numpy as np
        >>> n = np.log(np.array([0.25, 0.5, 0.25]))
        >>> z = np.array([[1.0, 0.0, -1.0]])
        >>> c = kl_ball_scale(n, z, 0.1)
        >>> w = np.exp(n + c * z) / np.exp(n + c * z).sum()
        >>> round(float((w * np.log(w / np.exp(n))).sum()), 12)
        0.1
    """
    r = float(kl_radius)
    if r == 0.0:
        return 0.0
    sup = float(-nominal[z.argmax(-1)].sum())
    if not r < sup:
        raise ValueError(
            f"kl_radius={r} is not reachable: the KL along this direction is below {sup:.6g} nats "
            "(sum over dims of -log P_nom of the most likely cell); use a smaller kl_radius"
        )
    p = np.exp(nominal)
    var0 = float((p * (z - (p * z).sum(-1, keepdims=True)) ** 2).sum())
    c = math.sqrt(2.0 * r / var0) if var0 > 0 else 1.0
    lo, hi = 0.0, math.inf
    tol = 1e-13 + 1e-12 * r
    for _ in range(200):
        f, df = _ray_kl(nominal, z, c)
        if abs(f - r) <= tol:
            return c
        if f < r:
            lo = c
        else:
            hi = c
        step = c - (f - r) / df if df > 0 else math.nan
        if math.isfinite(hi):
            c = step if lo < step < hi else 0.5 * (lo + hi)
            if hi - lo <= 4 * np.spacing(hi):
                return c
        else:
            c = step if math.isfinite(step) and step > c else 2.0 * c
    return c


@dataclass(frozen=True)
class KLBall:
    """The ``kl_ball`` noise distribution: a random kernel per episode on the KL ball's edge.

    See the module docstring for the kernel, its scale and the order of the random draws.

    Args:
        kl_radius (float): the KL of every drawn kernel to the nominal noise, nats per step summed
            over the velocity dimensions (TG's ``adversary.kl_target`` with ``kl_per_dim=false``).
        num_sigma_points (int): ``K``, the cells per dimension (odd, >= 3; TG's default 9).
        std (float): the nominal Gaussian noise's standard deviation, > 0.

    Raises:
        ValueError: ``kl_radius`` negative or not finite, or ``num_sigma_points`` / ``std`` invalid.
    """

    kl_radius: float
    num_sigma_points: int
    std: float

    def __post_init__(self) -> None:
        try:
            radius = float(self.kl_radius)
        except (TypeError, ValueError):
            raise ValueError(f"kl_radius must be a finite number >= 0, got {self.kl_radius!r}.") from None
        if not math.isfinite(radius) or radius < 0:
            raise ValueError(f"kl_radius must be a finite number >= 0, got {self.kl_radius!r}.")
        k, std = validate_sigma_point_args(self.num_sigma_points, self.std)
        object.__setattr__(self, "kl_radius", radius)
        object.__setattr__(self, "num_sigma_points", k)
        object.__setattr__(self, "std", std)

    @property
    def nominal_logits(self) -> torch.Tensor:
        """``[K]`` float32 ``log P_nom`` (what the adversary stores; the kernel of ``kl_radius=0``)."""
        return _nominal(self.num_sigma_points, self.std)[0]

    def max_radius(self, dim: int) -> float:
        """A radius every kernel of ``dim`` dimensions reaches: ``dim * -log max_k P_nom(k)``."""
        return float(-dim * _nominal(self.num_sigma_points, self.std)[1].max())

    def check_dim(self, dim: int, *, owner: str) -> None:
        """Refuses a ``kl_radius`` that some direction could not reach with ``dim`` velocity dims.

        Raises:
            ValueError: ``kl_radius >= dim * -log max_k P_nom(k)``.
        """
        bound = self.max_radius(dim)
        if not self.kl_radius < bound:
            raise ValueError(
                f"{owner}: kl_radius={self.kl_radius} must be below {bound:.6g} nats for {dim} velocity "
                f"dims and {self.num_sigma_points} sigma points (dims x -log of the largest nominal cell "
                "probability: beyond it some random directions cannot reach the radius)."
            )

    def draw_logits(self, generator: torch.Generator, shape: Sequence[int],
                    out: torch.Tensor | None = None) -> torch.Tensor:
        """One episode's kernel: ``[*shape, K]`` float32 logits, one ray scale per leading index.

        Draws ``[*shape, K]`` float64 normals from ``generator`` (one ``normal_`` fill; the kernel
        of ``shape = (*B, D)`` scales each ``[D, K]`` block to ``kl_radius``) and writes into ``out``
        when given (e.g. an env's row of a collector's buffer).
        """
        k = self.num_sigma_points
        shape = tuple(int(s) for s in shape)
        z = torch.empty((*shape, k), dtype=torch.float64).normal_(generator=generator)
        n32, n64 = _nominal(k, self.std)
        z_np = z.numpy().reshape(-1, shape[-1], k)
        logits = np.empty_like(z_np)
        for b in range(z_np.shape[0]):
            c = kl_ball_scale(n64, z_np[b], self.kl_radius)
            logits[b] = n64 + c * z_np[b]
        result = torch.from_numpy(logits.reshape(*shape, k)).to(torch.float32)
        if out is None:
            return result
        return out.copy_(result)

    def kernel(self, logits: torch.Tensor) -> SigmaPointKernel:
        """The :class:`~torchrl_tg.modules.SigmaPointKernel` of ``logits`` (exact mode)."""
        return SigmaPointKernel(logits, self.nominal_logits, std=self.std)
