"""Sharper tests of ``objectives/kl_budget.py``, ``tg_loss.py`` and ``value.py``.

Written for the mutation check (docs/results/mutation/): options that the TG-AC/TG-PG subclasses
forward, the value estimator's ``value_estimate`` with its parameters and time dimension, the KL
controller's bounds and plain-float input.
"""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from tests.test_tg_loss import make_actor, make_adversary, make_batch, make_critic
from torchrl_tg.objectives import RatioWeightedGAE, TGACLoss, TGPGLoss
from torchrl_tg.objectives.diagnostics import estimator_horizon
from torchrl_tg.objectives.kl_budget import KLBudgetController, recommended_ratio_clip


def test_kl_controller_takes_a_plain_float_and_repr_names_it():
    beta = torch.tensor(1.0)
    ctl = KLBudgetController(beta, kl_target=0.01, lr=0.1)
    ctl(None, {"kl": 0.1}, True)  # a float KL (a logged value), not a tensor
    assert float(beta) == pytest.approx(math.exp(0.1 * math.log(10.0)))
    assert repr(ctl) == f"KLBudgetController(kl_target=0.01, lr=0.1, beta={float(beta):.4g}, bounds=[0.001, 1000.0])"


def test_recommended_ratio_clip_accepts_any_product_above_one():
    c = recommended_ratio_clip(0.99, 0.95, max_product=1.5)
    assert c == pytest.approx(1.5 ** (1.0 / estimator_horizon(0.99, 0.95)), rel=1e-15)


@pytest.mark.parametrize("cls", [TGACLoss, TGPGLoss])
def test_unclipped_losses_forward_clip_and_normalisation(cls):
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    default = cls(actor, critic, adversary)
    assert default._unclipped and default.normalize_advantage is False
    loss = cls(actor, critic, adversary, clip_epsilon=0.1, normalize_advantage=True)
    assert not loss._unclipped and loss.normalize_advantage is True
    assert float(loss.clip_epsilon) == pytest.approx(0.1)


def test_value_estimate_is_forward_with_the_same_params_and_time_dim():
    actor, critic = make_actor(), make_critic()
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=critic)
    data = make_batch(actor, B=3, T=7)
    params = TensorDict.from_module(critic).detach().clone().apply(lambda x: x + 0.5)
    target = TensorDict.from_module(critic).detach().clone().apply(lambda x: x - 0.7)
    ref = est(data.clone(), params=params, target_params=target)["value_target"]
    plain = est(data.clone())["value_target"]
    assert not torch.allclose(ref, plain)
    before = data.clone()
    out = est.value_estimate(data, params=params, target_params=target)
    torch.testing.assert_close(out, ref)
    assert "value_target" not in data.keys() and (data == before).all()  # ran on a copy
    # time along dim 0: the same values, transposed
    data_t = data.clone().transpose(0, 1).contiguous()
    out_t = est.value_estimate(data_t, params=params, target_params=target, time_dim=0)
    torch.testing.assert_close(out_t.transpose(0, 1), ref)


def test_kl_controller_accepts_the_edges_of_its_arguments():
    beta = torch.tensor(0.5)
    ctl = KLBudgetController(beta, kl_target=0.01, lr=0.1, max_error_ratio=1.5, beta_min=0.5, beta_max=0.5)
    assert ctl.max_log_error == pytest.approx(math.log(1.5))
    assert ctl.step(1.0) == 0.5  # beta_min == beta_max: beta is fixed


def test_kl_controller_default_step_and_beta_precision():
    beta = torch.tensor(0.5, dtype=torch.float64)
    ctl = KLBudgetController(beta, kl_target=0.01)
    assert ctl.lr == 1e-3
    new = ctl.step(0.1)  # error log(10), inside the default cap log(10)
    expected = 0.5 * math.exp(1e-3 * math.log(10.0))
    assert new == pytest.approx(expected, rel=1e-15)
    assert float(beta) == pytest.approx(expected, rel=1e-15)  # written in beta's own float64


@pytest.mark.parametrize("name", ["lr", "beta_min", "beta_max", "max_error_ratio"])
def test_kl_controller_names_the_bad_argument(name):
    with pytest.raises(ValueError, match=f"^{name} must be a finite number > 0"):
        KLBudgetController(torch.tensor(1.0), kl_target=0.01, **{name: -1.0})


def test_kl_controller_refuses_an_integer_beta():
    with pytest.raises(TypeError, match="floating-point scalar buffer"):
        KLBudgetController(torch.tensor(1), kl_target=0.01)
