"""The shared mean / standard-error helper against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_tg.stats import SampleStats, sample_stats


def test_hand_computed_four_values():
    # mean 2.5; squared deviations 2.25, 0.25, 0.25, 2.25 sum to 5, / (n - 1) = 5 / 3
    s = sample_stats([1.0, 2.0, 3.0, 4.0])
    assert s.n == 4
    assert s.mean == 2.5
    assert s.std == pytest.approx(math.sqrt(5 / 3), rel=1e-15)
    assert s.sem == pytest.approx(math.sqrt(5 / 3) / 2, rel=1e-15)


def test_hand_computed_two_values_give_unit_sem():
    # [2, 4]: mean 3, variance (1 + 1) / 1 = 2, sem = sqrt(2) / sqrt(2) = 1
    assert sample_stats([2, 4]) == SampleStats(2, 3.0, math.sqrt(2.0), 1.0)


def test_constant_sample_has_zero_spread():
    assert sample_stats([1000.0, 1000.0, 1000.0]) == SampleStats(3, 1000.0, 0.0, 0.0)


def test_one_value_has_undefined_spread():
    s = sample_stats([7.5])
    assert (s.n, s.mean) == (1, 7.5) and math.isnan(s.std) and math.isnan(s.sem)
    assert sample_stats([7.5], undefined=0.0) == SampleStats(1, 7.5, 0.0, 0.0)


def test_arrays_and_tensors_match_lists():
    vals = [3.0, -1.0, 0.5, 8.25, 2.0]
    ref = sample_stats(vals)
    assert sample_stats(np.array(vals)) == ref
    assert sample_stats(torch.tensor(vals, dtype=torch.float64)) == ref
    assert sample_stats(v for v in vals) == ref
    # and agrees with numpy's ddof=1 statistics
    assert ref.std == pytest.approx(float(np.std(vals, ddof=1)), rel=1e-14)
    assert ref.sem == pytest.approx(float(np.std(vals, ddof=1) / np.sqrt(5)), rel=1e-14)


def test_nan_propagates():
    s = sample_stats([1.0, float("nan")])
    assert math.isnan(s.mean) and math.isnan(s.sem)


@pytest.mark.parametrize("bad,match", [([], "empty"), (["a", 1.0], "real numbers"), ([None], "real numbers")])
def test_bad_input_is_named(bad, match):
    with pytest.raises(ValueError, match=match):
        sample_stats(bad)
