"""Sample statistics for reports: the one mean / standard-error helper of the package.

The command-line reports (``torchrl_tg.evaluation``: ``torchrl-tg-evaluate``, ``torchrl-tg-summarize``)
and the evaluation episodes all state a mean with its standard error, ``std / sqrt(n)`` with the
unbiased (``n - 1``) sample standard deviation. This module computes it once, with only the
standard library, so every layer of the package (``tabular/`` included) can import it.

Examples:
    >>> from torchrl_tg.stats import sample_stats
    >>> s = sample_stats([2.0, 4.0])
    >>> s.n, s.mean, round(s.std, 6), s.sem
    (2, 3.0, 1.414214, 1.0)
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

__all__ = ["SampleStats", "sample_stats"]


class SampleStats(NamedTuple):
    """Mean and spread of a sample of ``n`` numbers.

    Attributes:
        n: the number of values.
        mean: their arithmetic mean.
        std: the sample standard deviation with ``n - 1`` in the denominator (undefined for one value).
        sem: the standard error of the mean, ``std / sqrt(n)`` (undefined for one value).
    """

    n: int
    mean: float
    std: float
    sem: float


def sample_stats(values: Iterable[float], *, undefined: float = math.nan) -> SampleStats:
    """Mean, unbiased standard deviation and standard error of ``values``.

    Non-finite values are kept (a diverged run's ``nan`` return makes the group's mean ``nan``,
    rather than vanishing from it).

    Args:
        values: one or more numbers (a list, a 1-D numpy array or torch tensor, any iterable).

    Keyword Args:
        undefined: the ``std`` and ``sem`` reported for a single value, where they are undefined
            (default ``nan``; evaluation statistics of one episode use ``0.0``).

    Returns:
        :class:`SampleStats` ``(n, mean, std, sem)``, plain Python floats.

    Raises:
        ValueError: ``values`` is empty or holds something that is not a real number.

    Examples:
        >>> from torchrl_tg.stats import sample_stats
        >>> s = sample_stats([1.0, 2.0, 3.0, 4.0])  # variance (2.25 + 0.25 + 0.25 + 2.25) / 3
        >>> s.mean, round(s.std ** 2, 12), round(s.sem, 6)
        (2.5, 1.666666666667, 0.645497)
        >>> sample_stats([7.0])
        SampleStats(n=1, mean=7.0, std=nan, sem=nan)
        >>> sample_stats([7.0], undefined=0.0).sem
        0.0
    """
    try:
        xs = [float(v) for v in values]
    except (TypeError, ValueError) as err:
        raise ValueError(f"sample_stats: values must be real numbers ({err})") from err
    n = len(xs)
    if n == 0:
        raise ValueError("sample_stats: values is empty; need at least one number")
    mean = math.fsum(xs) / n
    if n == 1:
        return SampleStats(1, mean, float(undefined), float(undefined))
    std = math.sqrt(math.fsum((x - mean) ** 2 for x in xs) / (n - 1))
    return SampleStats(n, mean, std, std / math.sqrt(n))
