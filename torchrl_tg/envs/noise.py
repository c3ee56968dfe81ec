"""The velocity noise: one draw and one write into the simulator, shared by every noisy env.

:class:`~torchrl_tg.envs.NoisyVelocity` (a TorchRL transform) and
:class:`~torchrl_tg.collectors.VectorCollector` (the lean collector) apply the same transition
noise (thesis section 4.2). Both go through this module, so the distribution, its float32
constants, the order of the random draws, the ``noise_source`` contract and the write into the
simulator exist once:

- :func:`check_noise_config` validates ``std`` and ``distribution``, :func:`check_noise_source` a
  ``noise_source`` (and :func:`noise_source_assignment_error` refuses assigning one);
  :func:`make_kl_ball` validates ``kl_ball``'s parameters and returns its
  :class:`~torchrl_tg.envs.kl_ball.KLBall` (the per-episode kernel: drawn on reset, sampled at
  every step; see :mod:`torchrl_tg.envs.kl_ball`);
- :func:`noise_scales` turns ``std`` into the float32 constants the draw multiplies by;
- :func:`draw_velocity_noise` draws ``[*B, D]`` values from one ``torch.Generator``: DR-G
  (``randn * std``), DR-U (``rand * 2a - a`` with ``a = sqrt(3) std``, so the standard deviation is
  ``std``), or nothing (``"none"``); :func:`draw_velocity_noise_rows` makes one such draw per
  env and generator into a reusable buffer;
- :func:`noise_from_source` calls a ``noise_source(tensordict) -> Tensor`` in place of the draw
  and checks what it returns;
- :func:`velocity_index` and :func:`perturb_velocity` add the noise to the simulator's velocity
  vector through a :class:`~torchrl_tg.envs.simulators.SimulatorProtocol` adapter and re-read the
  observation of the perturbed state.

Examples:
    >>> import gymnasium as gym
    >>> import torch
    >>> from torchrl_tg.envs.noise import (
    ...     draw_velocity_noise, noise_scales, perturb_velocity, velocity_index)
    >>> from torchrl_tg.envs.simulators import find_simulator
    >>> env = gym.make("CartPole-v1")
    >>> _ = env.reset(seed=0)
    >>> adapter, indices = find_simulator(env)
    >>> std, half_width = noise_scales(0.01)
    >>> noise = draw_velocity_noise("gaussian", std, half_width, (len(indices),),
    ...                             torch.Generator().manual_seed(0))
    >>> noise.shape, noise.dtype
    (torch.Size([2]), torch.float32)
    >>> before = env.unwrapped.state.copy()
    >>> obs = perturb_velocity(adapter, velocity_index(adapter, indices), noise.numpy())
    >>> bool(abs(obs[1] - before[1] - noise[0].item()) < 1e-6)  # x_dot moved by the noise
    True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_tg.envs.kl_ball import KLBall
from torchrl_tg.envs.simulators import SimulatorProtocol

__all__ = [
    "NOISE_DISTRIBUTIONS",
    "NoiseSource",
    "check_noise_config",
    "check_noise_source",
    "draw_velocity_noise",
    "draw_velocity_noise_rows",
    "make_kl_ball",
    "noise_from_source",
    "noise_scales",
    "noise_source_assignment_error",
    "perturb_velocity",
    "velocity_index",
]

#: ``fn(tensordict) -> Tensor[*B, D]`` replacing the nominal draw (e.g. an adversary's sample).
NoiseSource = Callable[[TensorDictBase], torch.Tensor]
#: The noise distributions: DR-G, DR-U, DR over TG's KL ball (:mod:`torchrl_tg.envs.kl_ball`) and
#: no noise.
NOISE_DISTRIBUTIONS = ("gaussian", "uniform", "kl_ball", "none")
#: dtype of every noise tensor, whatever torch's default dtype is.
NOISE_DTYPE = torch.float32


def check_noise_config(
    std: float,
    distribution: str,
    *,
    owner: str,
    std_name: str = "std",
    distribution_name: str = "distribution",
) -> float:
    """Validates a noise standard deviation and distribution; returns ``std`` as a float.

    Args:
        std: standard deviation, finite and ``>= 0``.
        distribution: one of :data:`NOISE_DISTRIBUTIONS`.

    Keyword Args:
        owner: the class named in error messages.
        std_name, distribution_name: the argument names named in error messages.

    Raises:
        ValueError: ``std`` is negative, non-finite or not a number, or ``distribution`` is unknown.

    Examples:
        >>> from torchrl_tg.envs.noise import check_noise_config
        >>> check_noise_config(0.01, "uniform", owner="Demo")
        0.01
        >>> check_noise_config(-1, "gaussian", owner="Demo")
        Traceback (most recent call last):
            ...
        ValueError: Demo: std must be a finite number >= 0, got -1.0.
    """
    try:
        std = float(std)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}: {std_name} must be a finite number >= 0, got {std!r}.") from None
    if not math.isfinite(std) or std < 0:
        raise ValueError(f"{owner}: {std_name} must be a finite number >= 0, got {std}.")
    if distribution not in NOISE_DISTRIBUTIONS:
        raise ValueError(
            f"{owner}: {distribution_name} must be one of {NOISE_DISTRIBUTIONS}, got {distribution!r}."
        )
    return std


def check_noise_source(fn: Any, *, owner: str, std: float | None = None,
                       std_name: str = "std") -> NoiseSource | None:
    """Returns ``fn`` if it can serve as a ``noise_source`` (a callable, or ``None`` for the draw).

    A source that states its nominal ``std`` (a trained adversary's
    :meth:`~torchrl_tg.modules.TransitionAdversary.noise_source`) reweights the nominal noise of
    that std: its log-ratios are only right if it equals the env's own ``std``.

    Keyword Args:
        owner: the class named in the error message.
        std: the env's (or collector's) nominal noise std, compared with ``fn.std`` if both are set.
        std_name: how ``std`` is called in ``owner``'s arguments.

    Raises:
        ValueError: ``fn`` is neither callable nor ``None``, or states a ``std`` other than ``std``.

    Examples:
        >>> from torchrl_tg.envs.noise import check_noise_source
        >>> check_noise_source(None, owner="Demo") is None
        True
        >>> check_noise_source(3, owner="Demo")
        Traceback (most recent call last):
            ...
        ValueError: Demo: noise_source must be callable or None, got int.
        >>> from torchrl_tg.modules import make_transition_adversary
        >>> adv = make_transition_adversary(3, 1, velocity_dim=1, std=0.1)
        >>> check_noise_source(adv.noise_source(), owner="Demo", std=0.01)
        Traceback (most recent call last):
            ...
        ValueError: Demo: the noise_source's adversary has std=0.1 but std=0.01; the adversary reweights the nominal noise of its own std, so they must be equal (build the adversary with std=0.01).
    """
    if fn is not None and not callable(fn):
        raise ValueError(f"{owner}: noise_source must be callable or None, got {type(fn).__name__}.")
    source_std = getattr(fn, "std", None)
    if std is not None and isinstance(source_std, (int, float)) and not math.isclose(
        float(source_std), float(std), rel_tol=1e-6, abs_tol=0.0
    ):
        raise ValueError(
            f"{owner}: the noise_source's adversary has std={float(source_std):.6g} but "
            f"{std_name}={float(std):.6g}; the adversary reweights the nominal noise of its own std, so "
            f"they must be equal (build the adversary with std={float(std):.6g})."
        )
    return fn


def make_kl_ball(
    std: float,
    distribution: str,
    *,
    kl_radius: float,
    num_sigma_points: int,
    owner: str,
    std_name: str = "std",
) -> KLBall | None:
    """The :class:`~torchrl_tg.envs.kl_ball.KLBall` of ``distribution="kl_ball"``, else ``None``.

    Args:
        std: the nominal noise's standard deviation (validated by :func:`check_noise_config`).
        distribution: the noise distribution.

    Keyword Args:
        kl_radius: KL of each episode's kernel to the nominal noise (nats per step, summed over the
            velocity dimensions), finite and ``>= 0``.
        num_sigma_points: cells per dimension, odd and ``>= 3``.
        owner: the class named in error messages.
        std_name: the name of ``std`` in error messages.

    Raises:
        ValueError: for ``kl_ball``: ``std`` is 0, ``kl_radius`` negative or not finite, or
            ``num_sigma_points`` not an odd integer ``>= 3``.

    Examples:
        >>> from torchrl_tg.envs.noise import make_kl_ball
        >>> make_kl_ball(0.01, "kl_ball", kl_radius=0.1, num_sigma_points=9, owner="Demo")
        KLBall(kl_radius=0.1, num_sigma_points=9, std=0.01)
        >>> make_kl_ball(0.01, "kl_ball", kl_radius=-1, num_sigma_points=9, owner="Demo")
        Traceback (most recent call last):
            ...
        ValueError: Demo: kl_radius must be a finite number >= 0, got -1.
    """
    if distribution != "kl_ball":
        return None
    if float(std) <= 0:
        raise ValueError(f"{owner}: distribution='kl_ball' reweights Gaussian noise of {std_name} > 0, "
                         f"got {std_name}={std}.")
    try:
        return KLBall(kl_radius, num_sigma_points, float(std))
    except ValueError as err:
        raise ValueError(f"{owner}: {err}") from None


def noise_source_assignment_error(owner: str, *, name: str, signature: str) -> AttributeError:
    """The error for ``obj.noise_source = fn``: the source is changed with ``set_noise_source``.

    Args:
        owner: the class.

    Keyword Args:
        name: what the message calls an instance (``"transform"``, ``"collector"``).
        signature: the callable's contract, e.g. ``"fn(td) -> Tensor[num_envs, D]"``.
    """
    return AttributeError(
        f"{owner}.noise_source cannot be assigned; call {name}.set_noise_source(fn) "
        f"({signature}, or None)."
    )


def noise_scales(std: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(std, sqrt(3) std)`` as 0-d float32 tensors: the scale of DR-G and DR-U's half-width.

    Uniform on ``[-a, a]`` with ``a = sqrt(3) std`` has standard deviation ``std``.
    """
    return (
        torch.tensor(std, dtype=NOISE_DTYPE),
        torch.tensor(math.sqrt(3.0) * std, dtype=NOISE_DTYPE),
    )


def draw_velocity_noise(
    distribution: str,
    std: torch.Tensor,
    half_width: torch.Tensor,
    shape: Sequence[int],
    generator: torch.Generator,
) -> torch.Tensor | None:
    """One nominal noise draw of ``shape`` from ``generator``; ``None`` for ``"none"`` (and for
    ``"kl_ball"``, whose draw is its episode kernel's: :class:`~torchrl_tg.envs.kl_ball.KLBall`).

    The draw is ``randn(shape) * std`` (gaussian) or ``rand(shape) * 2a - a`` (uniform), in
    float32 on the CPU; callers that need one stream per env call this once per generator, or
    :func:`draw_velocity_noise_rows` once for all.

    Args:
        distribution: ``"gaussian"``, ``"uniform"`` or ``"none"``.
        std, half_width: the float32 constants of :func:`noise_scales`.
        shape: ``[*B, D]``.
        generator: the ``torch.Generator`` drawn from.
    """
    if distribution not in ("gaussian", "uniform"):
        return None
    out = torch.empty(tuple(shape), dtype=NOISE_DTYPE)  # torch.randn / torch.rand: empty, then fill
    _unit_draw(distribution, out, generator)
    return _scale_draw(distribution, out, std, half_width)


def draw_velocity_noise_rows(
    distribution: str,
    std: torch.Tensor,
    half_width: torch.Tensor,
    rows: Sequence[torch.Tensor],
    generators: Sequence[torch.Generator],
    out: torch.Tensor,
) -> torch.Tensor:
    """One draw per row of ``out`` (``[N, D]``), row ``i`` from ``generators[i]``, in place.

    Row ``i`` holds the bits of ``draw_velocity_noise(distribution, std, half_width, (D,),
    generators[i])``: the unit draw is made per row (the same fill from the same generator), the
    scaling once for all rows (elementwise). ``rows`` are ``out``'s row views, made once by the
    caller (``list(out.unbind(0))``): for the collectors' per-step draw over ``N`` envs, slicing
    and stacking ``N`` tensors per step cost more than the draws.

    Examples:
        >>> import torch
        >>> std, a = noise_scales(0.1)
        >>> out = torch.empty(2, 3)
        >>> gens = [torch.Generator().manual_seed(s) for s in (0, 1)]
        >>> _ = draw_velocity_noise_rows("gaussian", std, a, list(out.unbind(0)), gens, out)
        >>> ref = draw_velocity_noise("gaussian", std, a, (3,), torch.Generator().manual_seed(1))
        >>> bool(torch.equal(out[1], ref))
        True
    """
    for row, g in zip(rows, generators):
        _unit_draw(distribution, row, g)
    return _scale_draw(distribution, out, std, half_width)


def _unit_draw(distribution: str, out: torch.Tensor, generator: torch.Generator) -> None:
    if distribution == "gaussian":
        out.normal_(generator=generator)
    else:
        out.uniform_(generator=generator)


def _scale_draw(distribution: str, x: torch.Tensor, std: torch.Tensor, half_width: torch.Tensor) -> torch.Tensor:
    if distribution == "gaussian":
        return x.mul_(std)
    return x.mul_(2 * half_width).sub_(half_width)


def noise_from_source(
    source: NoiseSource,
    tensordict: TensorDictBase,
    shape: Sequence[int],
    *,
    owner: str,
    batch: str = "*batch",
    observation_key: NestedKey = "observation",
) -> torch.Tensor:
    """Calls ``source(tensordict)`` and returns its noise as a detached float32 CPU tensor.

    Args:
        source: the ``noise_source`` callable.
        tensordict: what it is called on (the step input).
        shape: the shape it must return, ``[*B, D]``.

    Keyword Args:
        owner: the class named in error messages.
        batch: how the batch dimensions are described in error messages.
        observation_key: the observation entry checked when ``source`` fails on a dtype.

    Raises:
        ValueError: the output is not a tensor of ``shape``, or ``source`` fails on a float64
            observation with float32 weights (the message says to cast the observation with
            ``DoubleToFloat``).
    """
    shape = tuple(shape)
    try:
        noise = source(tensordict)
    except RuntimeError as err:
        obs = tensordict.get(observation_key, None)
        msg = str(err)
        dtype_error = "dtype" in msg or "scalar type" in msg or "Double" in msg
        if isinstance(obs, torch.Tensor) and obs.dtype == torch.float64 and dtype_error:
            raise ValueError(
                f"{owner}: noise_source failed on a float64 observation ({err}). Gym/MuJoCo envs "
                "observe float64; cast the observation with DoubleToFloat() placed right after "
                "NoisyVelocity: TransformedEnv(base, Compose(NoisyVelocity(...), DoubleToFloat(), "
                "...))."
            ) from err
        raise
    if not isinstance(noise, torch.Tensor) or tuple(noise.shape) != shape:
        got = tuple(noise.shape) if isinstance(noise, torch.Tensor) else type(noise)
        raise ValueError(
            f"{owner}: noise_source must return a tensor of shape {shape} "
            f"([{batch}, D] with D={shape[-1]} velocity dims), got {got}."
        )
    return noise.detach().to(device="cpu", dtype=NOISE_DTYPE)


def velocity_index(adapter: SimulatorProtocol, indices: Sequence[int]) -> np.ndarray | None:
    """The perturbed velocity entries as an index array, or ``None`` for the whole vector."""
    index = np.asarray(tuple(indices), dtype=np.int64)
    if np.array_equal(index, np.arange(int(adapter.velocity_size))):
        return None  # whole vector: plain in-place add
    return index


def perturb_velocity(
    adapter: SimulatorProtocol, index: np.ndarray | None, noise: np.ndarray
) -> np.ndarray:
    """Adds ``noise`` to the simulator's velocities and returns the observation it then shows.

    The velocity vector is read as float64, ``noise`` (float32) is added to the entries ``index``
    (:func:`velocity_index`; ``None``: all of them), the result is written back with
    ``adapter.set_velocity`` and ``adapter.observe()`` is returned.

    Args:
        adapter: the simulator adapter.
        index: perturbed entries, or ``None`` for the whole vector.
        noise: ``[*B, D]`` float32 noise.
    """
    velocity = np.array(adapter.get_velocity(), dtype=np.float64)
    if index is None:
        velocity += noise
    else:
        velocity[..., index] += noise
    adapter.set_velocity(velocity)
    return adapter.observe()
