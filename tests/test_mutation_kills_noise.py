"""``envs/noise.py``'s ``noise_from_source``: which error a failing or malformed source raises.

Written for the mutation check (docs/results/mutation/): the default observation key and the
dtype-error test decide between the DoubleToFloat hint and the source's own error.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_tg.envs.noise import draw_velocity_noise, noise_from_source, noise_scales


def _failing(message):
    def source(td):
        raise RuntimeError(message)

    return source


@pytest.mark.parametrize("message", ["expected scalar type Float but found Half",
                                     "mat1 and mat2 must have the same dtype",
                                     "found Double"])
def test_dtype_failure_on_a_float64_observation_names_double_to_float(message):
    td = TensorDict({"observation": torch.zeros(2, 3, dtype=torch.float64)}, [2])
    with pytest.raises(ValueError, match="DoubleToFloat"):
        noise_from_source(_failing(message), td, (2, 1), owner="NoisyVelocity")


def test_other_failures_are_the_sources_own():
    td = TensorDict({"observation": torch.zeros(2, 3, dtype=torch.float64)}, [2])
    with pytest.raises(RuntimeError, match="out of memory"):
        noise_from_source(_failing("out of memory"), td, (2, 1), owner="NoisyVelocity")
    # no observation at all: the source's error, not a KeyError
    with pytest.raises(RuntimeError, match="expected scalar type"):
        noise_from_source(_failing("expected scalar type Double"), TensorDict({}, [2]), (2, 1),
                          owner="NoisyVelocity")


def test_wrong_shape_message_names_the_batch():
    td = TensorDict({"observation": torch.zeros(2, 3)}, [2])
    with pytest.raises(ValueError, match=r"\(\[\*batch, D\] with D=1 velocity dims\)"):
        noise_from_source(lambda td: torch.zeros(2, 2), td, (2, 1), owner="NoisyVelocity")
    with pytest.raises(ValueError, match=r"got \(2, 2\)\.$"):
        noise_from_source(lambda td: torch.zeros(2, 2), td, (2, 1), owner="NoisyVelocity")
    with pytest.raises(ValueError, match=r"got <class 'list'>\.$"):
        noise_from_source(lambda td: [0.0, 0.0], td, (2, 1), owner="NoisyVelocity")
    out = noise_from_source(lambda td: torch.ones(2, 1, dtype=torch.float64), td, (2, 1), owner="x")
    assert out.dtype == torch.float32 and torch.equal(out, torch.ones(2, 1))


@pytest.mark.parametrize("distribution", ["gaussian", "uniform"])
def test_draws_are_float32_whatever_the_default_dtype(distribution):
    std, half_width = noise_scales(0.1)
    ref = draw_velocity_noise(distribution, std, half_width, (4, 2), torch.Generator().manual_seed(3))
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        out = draw_velocity_noise(distribution, std, half_width, (4, 2), torch.Generator().manual_seed(3))
    finally:
        torch.set_default_dtype(default)
    assert out.dtype == torch.float32 and torch.equal(out, ref)
