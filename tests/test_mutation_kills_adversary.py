"""Sharper tests of ``modules/adversary.py``, written for the mutation check (docs/results/mutation/)."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from torchrl_tg.modules import SigmaPointKernel, make_transition_adversary
from torchrl_tg.modules.sigma_points import _cell_tables, log_nominal_cell_probs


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



@pytest.mark.parametrize("sample_shape", [(), (3,)])
def test_thesis_samples_are_the_sigma_points_the_uniforms_pick(sample_shape):
    """Thesis mode: the cell is the first whose cumulative weight reaches ``u * total`` (a loop over
    the cells), the noise its sigma point ``(cell - h) * std * sqrt(2 ln 2)`` exactly, for a sample
    shape equal to the batch shape (the exact mode's CPU path's condition) and another."""
    g = torch.Generator().manual_seed(9)
    std, k = 0.1, 9
    logits = torch.randn(4, 2, k, generator=g)
    kernel = SigmaPointKernel(logits, log_nominal_cell_probs(k, std, dtype=torch.float32), std=std,
                              ratio_mode="thesis")
    shape = torch.Size(sample_shape) + kernel.batch_shape
    (u,) = kernel.draw_uniforms(shape, g)
    out = kernel.sample_from_uniforms((u,), shape)
    assert out.shape == shape and out.dtype == torch.float32
    w = torch.softmax(logits.double(), -1)
    spacing = std * math.sqrt(2 * math.log(2))
    for idx in itertools.product(*map(range, shape)):
        cdf = w[idx[-2:]].cumsum(-1)
        target = float(u[idx]) * float(cdf[-1])
        cell = min(sum(float(c) < target for c in cdf), k - 1)
        assert float(out[idx]) == pytest.approx((cell - k // 2) * spacing, rel=1e-6, abs=1e-9), idx


def test_far_tail_cells_are_sampled_on_the_torch_path():
    """K = 101 cells at std 0.1: the outer cells' nominal mass underflows (``any_underflow``), which
    only the torch path handles (``x = b - Exp(|b|)`` there); the CPU shortcut is not taken, so the
    samples are the torch path's, bit for bit, and finite."""
    k, std = 101, 0.1
    assert _cell_tables(k, std, "cpu").any_underflow
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 2, k, generator=g) * 3
    kernel = SigmaPointKernel(logits, log_nominal_cell_probs(k, std, dtype=torch.float32), std=std)
    uniforms = kernel.draw_uniforms(kernel.batch_shape, g)
    out = kernel.sample_from_uniforms(uniforms)
    ref = kernel._sample_from_uniforms_torch(kernel.log_weights.exp().cumsum(-1), uniforms, kernel.batch_shape)
    assert torch.equal(out, ref) and torch.isfinite(out).all()


@pytest.mark.parametrize("ratio_mode", ["exact", "thesis"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_samples_are_in_the_logits_dtype_on_the_torch_path(ratio_mode, dtype):
    """The torch path (a sample shape other than the batch shape) returns the logits' dtype, and the
    same values as the batch-shaped draws of each sample row (the CPU path where it is taken)."""
    g = torch.Generator().manual_seed(10)
    kernel = SigmaPointKernel(torch.randn(4, 2, 9, generator=g, dtype=dtype),
                              log_nominal_cell_probs(9, 0.1, dtype=dtype), std=0.1, ratio_mode=ratio_mode)
    uniforms = kernel.draw_uniforms((3, 4, 2), g)
    out = kernel.sample_from_uniforms(uniforms, (3, 4, 2))
    assert out.dtype == dtype and out.shape == (3, 4, 2)
    for i in range(3):
        row = kernel.sample_from_uniforms([u[i] for u in uniforms])
        assert row.dtype == dtype and torch.equal(out[i], row)


def test_action_features_in_the_observation_dtype_and_one_hot_shapes():
    """A float64 action is cast to the float32 observation's dtype; a one-hot integer action with a
    time dimension ``[B, T, n]`` (T != n, n = 4 and 2) is read as one-hot, and an index ``[B, T, 1]`` as its one-hot; with one discrete action (n = 1) a
    ``[B, 1]`` integer action is an index (0), whose one-hot feature is 1."""
    obs = torch.randn(2, 5, 3)
    adv = make_transition_adversary(3, 4, velocity_dim=1, std=0.1)
    x = adv._action_features(torch.randn(2, 5, 2, dtype=torch.float64), obs)
    assert x.dtype == torch.float32
    idx = torch.randint(4, (2, 5), generator=torch.Generator().manual_seed(11))
    one_hot = torch.nn.functional.one_hot(idx, 4)
    assert torch.equal(adv._action_features(one_hot, obs), one_hot.float())
    # an index with its feature dim, [B, T, 1]
    assert torch.equal(adv._action_features(idx.unsqueeze(-1), obs), one_hot.float())
    two = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)  # CartPole's two actions
    pair = torch.nn.functional.one_hot(idx % 2, 2)
    assert torch.equal(two._action_features(pair, obs), pair.float())
    single = make_transition_adversary(3, 1, velocity_dim=1, std=0.1)
    assert torch.equal(single._action_features(torch.zeros(6, 1, dtype=torch.long), torch.randn(6, 3)),
                       torch.ones(6, 1))


def test_integer_observations_are_read_as_floats():
    """An integer observation (a grid world's) gives the network input of the same values as floats."""
    from tensordict import TensorDict

    adv = make_transition_adversary(3, 2, velocity_dim=1, std=0.1)
    obs = torch.randint(-3, 4, (5, 3), generator=torch.Generator().manual_seed(12))
    action = torch.randn(5, 2)
    x = adv.network_input(TensorDict(observation=obs, action=action, batch_size=[5]))
    ref = adv.network_input(TensorDict(observation=obs.float(), action=action, batch_size=[5]))
    assert x.dtype == torch.float32 and torch.equal(x, ref)
