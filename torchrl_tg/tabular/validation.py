"""Input conversion and validation shared by the tabular toolkit.

Every public function of :mod:`torchrl_tg.tabular` accepts numpy arrays or torch tensors, works
internally on torch float64 tensors, and returns the kind of array it was given (numpy in, numpy
out; torch in, torch out with the input's floating dtype and device). The helpers here do that
conversion and raise :class:`ValueError` with a message naming the offending argument.

Examples:
    >>> import numpy as np
    >>> from torchrl_tg.tabular.validation import check_kernel
    >>> P = np.full((2, 1, 2), 0.5)
    >>> check_kernel(P).shape
    torch.Size([2, 1, 2])
    >>> check_kernel(np.ones((2, 1, 2)))
    Traceback (most recent call last):
    ...
    ValueError: P: rows must sum to 1 (within 1e-06); worst row (s=0, a=0) sums to 2
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = [
    "ROW_TOL",
    "as_tensor",
    "check_beta",
    "check_gamma",
    "check_initial_distribution",
    "check_kernel",
    "check_policy",
    "check_radius",
    "check_reward",
    "check_terminal",
    "like",
]

ROW_TOL = 1e-6


def as_tensor(x: Any, name: str, *, allow_neg_inf: bool = False) -> torch.Tensor:
    """Converts ``x`` to a float64 torch tensor (keeping a torch input's device).

    Args:
        x: a numpy array, torch tensor, list or scalar.
        name: the argument name used in error messages.

    Keyword Args:
        allow_neg_inf: accept ``-inf`` entries (logits of impossible transitions).

    Returns:
        A detached float64 tensor.
    """
    if isinstance(x, torch.Tensor):
        t = x.detach().to(torch.float64)
    else:
        try:
            t = torch.as_tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from err
    bad = torch.isnan(t) | (t == float("inf"))
    if not allow_neg_inf:
        bad = bad | (t == float("-inf"))
    if bool(bad.any()):
        raise ValueError(f"{name}: contains non-finite entries")
    return t


def like(ref: Any, t: torch.Tensor) -> Any:
    """Returns ``t`` as the same kind of array as ``ref`` (numpy or torch)."""
    if isinstance(ref, torch.Tensor):
        dtype = ref.dtype if ref.dtype.is_floating_point else torch.float64
        return t.to(device=ref.device, dtype=dtype)
    return t.detach().cpu().numpy()


def _check_rows(t: torch.Tensor, name: str) -> None:
    if bool((t < 0).any()):
        idx = tuple(int(i) for i in torch.nonzero(t < 0)[0])
        raise ValueError(f"{name}: negative entry {float(t[idx]):.3g} at index {idx}")
    sums = t.sum(-1)
    err = (sums - 1.0).abs()
    if bool((err > ROW_TOL).any()):
        worst = torch.nonzero(err == err.max())[0]
        labels = ("s", "a")[: len(worst)]
        where = ", ".join(f"{k}={int(v)}" for k, v in zip(labels, worst, strict=True))
        raise ValueError(
            f"{name}: rows must sum to 1 (within {ROW_TOL:g}); worst row ({where}) sums to "
            f"{float(sums[tuple(worst)]):.6g}"
        )


def check_kernel(P: Any, name: str = "P") -> torch.Tensor:
    """Validates a transition kernel ``P[s, a, s']`` (non-negative rows summing to 1)."""
    t = as_tensor(P, name)
    if t.ndim != 3 or t.shape[0] != t.shape[2]:
        raise ValueError(f"{name}: expected shape [S, A, S], got {list(t.shape)}")
    if t.shape[0] == 0 or t.shape[1] == 0:
        raise ValueError(f"{name}: needs at least one state and one action")
    _check_rows(t, name)
    return t


def check_reward(R: Any, S: int, A: int, name: str = "R") -> torch.Tensor:
    """Validates a reward ``R[s, a, s']`` (or ``R[s, a]``, broadcast over ``s'``)."""
    t = as_tensor(R, name)
    if t.shape == (S, A):
        t = t[:, :, None].expand(S, A, S).clone()
    if tuple(t.shape) != (S, A, S):
        raise ValueError(f"{name}: expected shape [{S}, {A}, {S}] or [{S}, {A}], got {list(t.shape)}")
    return t


def check_policy(pi: Any, S: int, A: int, name: str = "pi") -> torch.Tensor:
    """Validates a stochastic policy ``pi[s, a]``."""
    t = as_tensor(pi, name)
    if tuple(t.shape) != (S, A):
        raise ValueError(f"{name}: expected shape [{S}, {A}], got {list(t.shape)}")
    _check_rows(t, name)
    return t


def check_gamma(gamma: float) -> float:
    """Validates a discount factor in ``[0, 1]``."""
    try:
        g = float(gamma)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gamma: expected a number, got {type(gamma).__name__}") from err
    if not 0.0 <= g <= 1.0:
        raise ValueError(f"gamma: must lie in [0, 1], got {g}")
    return g


def check_radius(radius: Any, shape: tuple[int, ...] | None = None) -> torch.Tensor:
    """Validates a KL radius (a non-negative scalar, or one per (s, a) when ``shape`` is given)."""
    t = as_tensor(radius, "radius")
    if bool((t < 0).any()):
        raise ValueError(f"radius: must be >= 0, got min {float(t.min())}")
    if shape is not None and t.ndim > 0:
        try:
            t = t.expand(shape)
        except RuntimeError as err:
            raise ValueError(f"radius: shape {list(t.shape)} does not broadcast to {list(shape)}") from err
    return t


def check_beta(beta: Any) -> float:
    """Validates a KL penalty weight ``beta > 0``."""
    try:
        b = float(beta)
    except (TypeError, ValueError) as err:
        raise ValueError(f"beta: expected a number, got {type(beta).__name__}") from err
    if not (b > 0.0 and np.isfinite(b)):
        raise ValueError(f"beta: must be a finite number > 0, got {b}")
    return b


def check_terminal(terminal: Any, S: int) -> torch.Tensor:
    """Returns a boolean mask ``[S]`` of terminal states (``None``: no terminal state).

    ``terminal`` is a boolean mask of length ``S`` or a list of state indices.
    """
    mask = torch.zeros(S, dtype=torch.bool)
    if terminal is None:
        return mask
    if isinstance(terminal, torch.Tensor):
        arr = terminal.detach().cpu().numpy()
    else:
        arr = np.asarray(terminal)
    if arr.dtype == bool:
        if arr.shape != (S,):
            raise ValueError(f"terminal: a boolean mask must have shape [{S}], got {list(arr.shape)}")
        return torch.as_tensor(arr.copy())
    if arr.size == 0:
        return mask
    if not np.issubdtype(arr.dtype, np.integer) or arr.ndim != 1:
        raise ValueError("terminal: expected a boolean mask [S] or a 1-d list of state indices")
    if arr.min() < 0 or arr.max() >= S:
        raise ValueError(f"terminal: state indices must lie in [0, {S}), got {arr.tolist()}")
    mask[torch.as_tensor(arr)] = True
    return mask


def check_initial_distribution(mu: Any, S: int, A: int) -> torch.Tensor:
    """Validates an initial distribution over states ``[S]`` or state-action pairs ``[S, A]``."""
    t = as_tensor(mu, "initial_distribution")
    if tuple(t.shape) not in ((S,), (S, A)):
        raise ValueError(
            f"initial_distribution: expected shape [{S}] or [{S}, {A}], got {list(t.shape)}"
        )
    if bool((t < 0).any()):
        raise ValueError("initial_distribution: negative entries")
    if abs(float(t.sum()) - 1.0) > ROW_TOL:
        raise ValueError(f"initial_distribution: must sum to 1, sums to {float(t.sum()):.6g}")
    return t
