"""Running observation normalisation and return-based reward scaling, updated from whole batches.

Both keep their statistics in buffers (``float64``), so they live in ``state_dict`` and are
checkpointed with the networks that own them. Statistics change only when ``update`` (or, for the
reward scaler, ``scale(..., update=True)``) is called: a forward pass never updates them, so the
same batch normalised twice gives the same result.

The running statistics follow gym's ``RunningMeanStd`` (prior ``mean=0, var=1, count=1e-4``) with
the parallel (Chan et al.) merge, which is exact: merging a batch equals feeding its samples one at
a time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["RunningMeanStd", "ObservationNormalizer", "RewardScaler"]


def _check_positive(name: str, value: float, *, allow_inf: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number > 0, got {value!r}.") from None
    if math.isnan(v) or v <= 0 or (math.isinf(v) and not allow_inf):
        raise ValueError(
            f"{name} must be a {'' if allow_inf else 'finite '}number > 0, got {value!r}."
        )
    return v


class RunningMeanStd(nn.Module):
    """Running mean and (population) variance of a feature vector, merged batch by batch.

    Args:
        shape (int or sequence of int): the feature shape (trailing dims of the updates).

    Keyword Args:
        count_prior (float): initial pseudo-count, as gym's ``epsilon``. Defaults to ``1e-4``.

    Examples:
        >>> import torch
        >>> rms = RunningMeanStd(2)
        >>> rms.update(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
        >>> rms.mean.float().round(decimals=2), rms.var.float().round(decimals=2)
        (tensor([2., 4.]), tensor([1., 4.]))
    """

    def __init__(self, shape: int | Sequence[int], *, count_prior: float = 1e-4) -> None:
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        if any((not isinstance(s, int)) or s < 1 for s in shape):
            raise ValueError(f"shape must be positive integers, got {shape!r}.")
        count_prior = _check_positive("count_prior", count_prior)
        super().__init__()
        self.shape = torch.Size(shape)
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(count_prior, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merges all samples of ``x`` (shape ``[*N, *shape]``) into the statistics."""
        n_feat = len(self.shape)
        if x.ndim < n_feat or tuple(x.shape[x.ndim - n_feat :]) != tuple(self.shape):
            raise ValueError(
                f"expected samples with trailing shape {tuple(self.shape)}, got {tuple(x.shape)}."
            )
        x = x.detach().to(device=self.mean.device, dtype=torch.float64).reshape(-1, *self.shape)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        delta = batch_mean - self.mean
        total = self.count + n
        new_mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + batch_var * n + delta.square() * (self.count * n / total)
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)


class ObservationNormalizer(TensorDictModuleBase):
    """Running mean/std observation normaliser, like gym's ``NormalizeObservation`` plus a clip.

    ``forward`` reads ``in_keys[0]`` (default ``"observation"``) and writes
    ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)`` to ``out_keys[0]`` (default
    ``"observation_normalized"``). :meth:`normalize` does the same on a plain tensor, which is how
    networks (actor, critic, :class:`~torchrl_tg.modules.TransitionAdversary`) share one instance.
    Statistics change only through :meth:`update`, typically once per collected batch, before the
    losses run; normalisation is not differentiated through the statistics (they are buffers).

    Args:
        shape (int or sequence of int): the observation shape.

    Keyword Args:
        in_keys (NestedKey): observation key. Defaults to ``"observation"``.
        out_keys (NestedKey): output key. Defaults to ``"observation_normalized"``.
        epsilon (float): added to the variance. Defaults to ``1e-8`` (gym's value).
        clip (float): symmetric clip of the normalised value; ``math.inf`` disables it.
            Defaults to ``10.0`` (CleanRL's ``clip(obs, -10, 10)``).
        count_prior (float): initial pseudo-count of the running statistics. Defaults to ``1e-4``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> norm = ObservationNormalizer(3)
        >>> norm.update(torch.randn(100, 3) * 5 + 2)
        >>> td = norm(TensorDict(observation=torch.randn(4, 3) * 5 + 2, batch_size=[4]))
        >>> td["observation_normalized"].shape
        torch.Size([4, 3])
        >>> bool((norm.normalize(td["observation"]) == td["observation_normalized"]).all())
        True
        >>> sorted(norm.state_dict())
        ['rms.count', 'rms.mean', 'rms.var']
    """

    def __init__(
        self,
        shape: int | Sequence[int],
        *,
        in_keys: NestedKey = "observation",
        out_keys: NestedKey = "observation_normalized",
        epsilon: float = 1e-8,
        clip: float = 10.0,
        count_prior: float = 1e-4,
    ) -> None:
        epsilon = _check_positive("epsilon", epsilon)
        clip = _check_positive("clip", clip, allow_inf=True)
        super().__init__()
        self.rms = RunningMeanStd(shape, count_prior=count_prior)
        self.in_keys = [in_keys]
        self.out_keys = [out_keys]
        self.epsilon = epsilon
        self.clip = clip

    @property
    def mean(self) -> torch.Tensor:
        return self.rms.mean

    @property
    def var(self) -> torch.Tensor:
        return self.rms.var

    @property
    def count(self) -> torch.Tensor:
        return self.rms.count

    def update(self, observations: torch.Tensor | TensorDictBase) -> None:
        """Merges a batch of observations ``[*N, *shape]`` (or a tensordict's ``in_keys[0]``)."""
        if isinstance(observations, TensorDictBase):
            observations = observations.get(self.in_keys[0])
        self.rms.update(observations)

    def _cast_stats(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, sqrt(var + eps))`` cast to ``dtype``/``device``, cached until the buffers change.

        The collection loop normalises one observation per step, and recomputing the cast statistics
        at every step is a visible part of a 1-env step (``docs/results/overheads.md``). Any in-place write to the buffers (``update``,
        ``load_state_dict``) bumps their version counters, which invalidates the cache.
        """
        mean, var = self.rms.mean, self.rms.var
        key = (mean._version, var._version, mean.data_ptr(), var.data_ptr(), dtype, device)
        cache = self.__dict__.get("_stats_cache")
        if cache is None or cache[0] != key:
            stats = (mean.to(device=device, dtype=dtype),
                     torch.sqrt(var + self.epsilon).to(device=device, dtype=dtype))
            cache = (key, stats)
            self.__dict__["_stats_cache"] = cache
        return cache[1]

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``clip((x - mean) / sqrt(var + epsilon))`` in ``x``'s dtype (float) and device."""
        dtype = x.dtype if x.is_floating_point() else torch.get_default_dtype()
        mean, scale = self._cast_stats(dtype, x.device)
        out = (x.to(dtype) - mean) / scale
        if math.isfinite(self.clip):
            out = out.clamp(-self.clip, self.clip)
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.normalize(tensordict.get(self.in_keys[0])))
        return tensordict


def _f64(x: torch.Tensor) -> np.ndarray:
    return x.detach().to(device="cpu", dtype=torch.float64).numpy()


def _bool(x: torch.Tensor) -> np.ndarray:
    return x.detach().to(device="cpu", dtype=torch.bool).numpy()


def _discounted_returns(r: np.ndarray, d: np.ndarray, ret: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``R_t = r_t + gamma * R_{t-1}``, restarting after ``done`` (time at ``-2``), and the last ``R``.

    Sequential in time; it runs on numpy views of float64 CPU copies: the same IEEE double
    operations in the same order as torch ops (bitwise equal), at a sixth of the per-step
    dispatch cost. Elementwise across the leading dims, so rows stacked together keep their bits.
    """
    ret = ret.copy()
    steps = np.empty_like(r)
    for t in range(r.shape[-2]):
        ret = r[..., t, :] + gamma * ret
        steps[..., t, :] = ret
        ret = np.where(d[..., t, :], 0.0, ret)
    return steps, ret


class RewardScaler(TensorDictModuleBase):
    """Scales rewards by the running std of the discounted return (gym's ``NormalizeReward``).

    Per environment, the discounted return ``R_t = r_t + gamma * (1 - done_{t-1}) * R_{t-1}`` is
    accumulated over a batch ``[*B, T, 1]`` (time at ``-2``), carrying ``R`` across batches in a
    buffer; every ``R_t`` of the batch is merged into a running variance, and rewards are returned as
    ``clip(r / sqrt(var + epsilon), -clip, clip)``. ``done`` marks episode ends (terminated *or*
    truncated): the return restarts on the step after. This is the recursion of gym <= 0.23's
    ``NormalizeReward`` (used by CleanRL's ``ppo_continuous_action``); gymnasium 1.x resets with
    ``terminated`` of the *current* step instead, one step early. Unlike gym, which scales each
    reward with the variance known at its step, a batch is scaled with the variance after merging
    the whole batch.

    Args:
        batch_shape (sequence of int): the environments' batch shape ``B`` (``()`` for one env).

    Keyword Args:
        gamma (float): discount in ``[0, 1]``. Defaults to ``0.99``.
        epsilon (float): added to the variance. Defaults to ``1e-8``.
        clip (float): clip of the scaled reward. Defaults to ``10.0``.
        count_prior (float): initial pseudo-count. Defaults to ``1e-4``.
        in_keys (sequence of NestedKey): reward and done keys of :meth:`forward`.
            Defaults to ``(("next", "reward"), ("next", "done"))``.
        out_keys (NestedKey): where :meth:`forward` writes the scaled reward.
            Defaults to ``("next", "reward")`` (in place).

    Examples:
        >>> import torch
        >>> scaler = RewardScaler((2,), gamma=0.9)
        >>> reward = torch.ones(2, 5, 1)
        >>> done = torch.zeros(2, 5, 1, dtype=torch.bool)
        >>> out = scaler.scale(reward, done)
        >>> out.shape
        torch.Size([2, 5, 1])
        >>> scaler.returns.squeeze(-1).float()
        tensor([4.0951, 4.0951])
    """

    def __init__(
        self,
        batch_shape: Sequence[int] = (),
        *,
        gamma: float = 0.99,
        epsilon: float = 1e-8,
        clip: float = 10.0,
        count_prior: float = 1e-4,
        in_keys: Sequence[NestedKey] = (("next", "reward"), ("next", "done")),
        out_keys: NestedKey = ("next", "reward"),
    ) -> None:
        if not (0.0 <= float(gamma) <= 1.0):
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}.")
        epsilon = _check_positive("epsilon", epsilon)
        clip = _check_positive("clip", clip, allow_inf=True)
        batch_shape = torch.Size(batch_shape)
        super().__init__()
        self.rms = RunningMeanStd(1, count_prior=count_prior)
        self.register_buffer("returns", torch.zeros(*batch_shape, 1, dtype=torch.float64))
        self.batch_shape = batch_shape
        self.gamma = float(gamma)
        self.epsilon = epsilon
        self.clip = clip
        self.in_keys = list(in_keys)
        self.out_keys = [out_keys]

    @property
    def var(self) -> torch.Tensor:
        return self.rms.var

    def reset_returns(self) -> None:
        """Zeroes the carried discounted returns (e.g. after resetting all envs)."""
        self.returns.zero_()

    def _check(self, reward: torch.Tensor, done: torch.Tensor) -> None:
        if reward.ndim < 2 or reward.shape[-1] != 1:
            raise ValueError(f"reward must be shaped [*B, T, 1], got {tuple(reward.shape)}.")
        if tuple(reward.shape[:-2]) != tuple(self.batch_shape):
            raise ValueError(
                f"reward batch shape {tuple(reward.shape[:-2])} does not match "
                f"batch_shape={tuple(self.batch_shape)}."
            )
        if done.shape != reward.shape:
            raise ValueError(
                f"done must have reward's shape {tuple(reward.shape)}, got {tuple(done.shape)}."
            )

    @torch.no_grad()
    def scale(
        self, reward: torch.Tensor, done: torch.Tensor, *, update: bool = True
    ) -> torch.Tensor:
        """Scales a batch of rewards ``[*B, T, 1]`` given episode ends ``done`` (same shape).

        With ``update=True`` (default) the carried returns and the running variance are advanced
        by this batch first; with ``update=False`` the current variance is used and nothing changes.
        """
        self._check(reward, done)
        if update:
            steps, ret = _discounted_returns(_f64(reward), _bool(done), self.returns.detach().cpu().numpy(), self.gamma)
            self._merge(steps, ret)
        return self._scaled(reward)

    def _merge(self, steps: np.ndarray, ret: np.ndarray) -> None:
        """Merges a batch's discounted returns into the running variance; carries the last ones."""
        self.rms.update(torch.from_numpy(steps).to(self.returns.device).reshape(-1, 1))
        self.returns.copy_(torch.from_numpy(ret))

    @staticmethod
    @torch.no_grad()
    def scale_together(scalers: Sequence[RewardScaler], rewards: Sequence[torch.Tensor],
                       dones: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """``[sc.scale(r, d) for ...]`` with one time recursion for all (a seed group's scalers).

        The recursion is elementwise across its rows, so one loop over the stacked ``[S, *B, T, 1]``
        batch gives each scaler the bits of its own; the variance updates stay per scaler. Why: the
        loop over ``T`` costs the same whatever its width (``docs/results/overheads.md``), so one
        loop serves the group. The scalers must share ``gamma`` and ``batch_shape``, the rewards their shape.
        """
        first = scalers[0]
        if (len({(sc.gamma, tuple(sc.batch_shape)) for sc in scalers}) != 1
                or len({tuple(r.shape) for r in rewards}) != 1):
            raise ValueError("RewardScaler.scale_together: the scalers differ in gamma or batch shape, "
                             "or the rewards in shape.")
        for r, d in zip(rewards, dones):
            first._check(r, d)
        steps, ret = _discounted_returns(np.stack([_f64(r) for r in rewards]), np.stack([_bool(d) for d in dones]),
                                         np.stack([sc.returns.detach().cpu().numpy() for sc in scalers]),
                                         first.gamma)
        for s, sc in enumerate(scalers):
            sc._merge(np.ascontiguousarray(steps[s]), ret[s])
        return [sc._scaled(r) for sc, r in zip(scalers, rewards)]

    def _scaled(self, reward: torch.Tensor) -> torch.Tensor:
        """``clip(reward / sqrt(var + epsilon))`` with the current variance."""
        dtype = reward.dtype if reward.is_floating_point() else torch.get_default_dtype()
        scale = torch.sqrt(self.rms.var + self.epsilon).to(device=reward.device, dtype=dtype)
        out = reward.to(dtype) / scale
        if math.isfinite(self.clip):
            out = out.clamp(-self.clip, self.clip)
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Scales ``in_keys[0]`` of a ``[*B, T]`` tensordict (time last) and updates the statistics."""
        reward = tensordict.get(self.in_keys[0])
        done = tensordict.get(self.in_keys[1])
        tensordict.set(self.out_keys[0], self.scale(reward, done.expand_as(reward)))
        return tensordict
