"""Sharper tests of ``modules/adversary.py``, written for the mutation check (docs/results/mutation/)."""

from __future__ import annotations

import pytest
import torch

from torchrl_tg.modules import SigmaPointKernel, make_transition_adversary
from torchrl_tg.modules.sigma_points import log_nominal_cell_probs


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_velocity_dim_is_checked_by_name(bad):
    with pytest.raises(ValueError, match=r"^velocity_dim must be an integer >= 1, got "):
        make_transition_adversary(3, 1, velocity_dim=bad, std=0.1)


@pytest.mark.parametrize("ratio_mode, count", [("exact", 2), ("thesis", 1)])
def test_uniforms_are_drawn_on_the_logits_device(ratio_mode, count):
    """``draw_uniforms`` allocates float64 uniforms on the logits' device (``meta`` stands in for an
    accelerator, as in tests/test_mutation_kills_sigma_points.py): the cells' and, in exact mode, the
    in-cell ones."""
    nominal = log_nominal_cell_probs(9, 0.1, dtype=torch.float32)
    kernel = SigmaPointKernel(torch.zeros(4, 2, 9, device="meta"), nominal.to("meta"), std=0.1,
                              ratio_mode=ratio_mode)
    uniforms = kernel.draw_uniforms((3, 4, 2))
    assert len(uniforms) == count == kernel.num_uniforms
    for u in uniforms:
        assert (u.device.type, u.dtype, tuple(u.shape)) == ("meta", torch.float64, (3, 4, 2))

