"""Sharper tests of ``objectives/kl_budget.py``, ``tg_loss.py`` and ``value.py``.

Written for the mutation check (docs/results/mutation/): options that the TG-AC/TG-PG subclasses
forward, the value estimator's ``value_estimate`` with its parameters and time dimension, the KL
controller's bounds and plain-float input.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from tests.test_tg_loss import make_actor, make_adversary, make_batch, make_critic
from torchrl_tg.objectives import RatioWeightedGAE, TGACLoss, TGPGLoss, TGPPOLoss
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


# -- RatioWeightedGAE (objectives/value.py) ---------------------------------------------------


def _ratio_gae_reference(data, gamma, lmbda, log_ratio, **kwargs):
    """The functional estimator on the batch's own values (what the module must reproduce)."""
    from torchrl_tg.objectives import ratio_weighted_gae_terms

    done = data["next", "done"]
    return ratio_weighted_gae_terms(
        gamma, lmbda, data["state_value"], data["next", "state_value"], data["next", "reward"],
        done, data["next", "terminated"], log_ratio.masked_fill(done, 0.0), **kwargs,
    )


def test_for_loss_on_a_module_without_critic_or_adversary_attributes():
    import types

    from tests.test_ratio_gae import _batch

    est = RatioWeightedGAE.for_loss(types.SimpleNamespace(), gamma=0.9, lmbda=0.8)
    assert est.value_network is None and est.adversary_network is None
    assert est.collection == "nominal"
    data = _batch()
    data["state_value"] = torch.randn(3, 10, 1)
    data["next", "state_value"] = torch.randn(3, 10, 1)
    data["log_transition_ratio"] = 0.3 * torch.randn(3, 10, 1)
    out = est(data.clone())
    ref = _ratio_gae_reference(data, 0.9, 0.8, data["log_transition_ratio"])
    torch.testing.assert_close(out["advantage"], ref.advantage)


class _OptionalInputAdversary(torch.nn.Module):
    """The test's table adversary with a third, optional input that it ignores when absent."""

    def __init__(self):
        super().__init__()
        from tests.test_ratio_gae import TableAdversary

        self.table = TableAdversary()

    def forward(self, obs, noise, extra=None):
        assert extra is None
        return self.table(obs, noise)


def test_estimator_runs_an_adversary_with_an_absent_optional_input():
    from tensordict.nn import TensorDictModule

    from tests.test_ratio_gae import _batch

    adversary = TensorDictModule(
        _OptionalInputAdversary(),
        ["observation", ("next", "transition_noise"), "not_in_the_data"],
        ["transition_log_prob", "log_transition_ratio", "transition_kl"],
    )
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=None, adversary_network=adversary)
    data = _batch()
    data["state_value"] = torch.randn(3, 10, 1)
    data["next", "state_value"] = torch.randn(3, 10, 1)
    out = est(data.clone())
    with torch.no_grad():
        _, log_ratio, _ = adversary.module.table(data["observation"], data["next", "transition_noise"])
    torch.testing.assert_close(out["log_transition_ratio"], log_ratio, rtol=0, atol=0)
    ref = _ratio_gae_reference(data, 0.9, 0.8, log_ratio)
    torch.testing.assert_close(out["advantage"], ref.advantage)


def test_set_keys_checks_the_value_key_against_the_critic():
    from tests.test_ratio_gae import _critic

    est = RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=_critic())
    with pytest.raises(KeyError, match=r"value key 'v' not found in value network out_keys \['state_value'\]"):
        est.set_keys(value="v")
    assert est.tensor_keys.value == "state_value"
    est.set_keys(value="state_value")  # the critic's own key is accepted
    assert est.tensor_keys.value == "state_value"


def test_monte_carlo_without_a_critic_uses_the_values_in_the_data():
    from tests.test_ratio_gae import _batch, assert_monte_carlo_outputs

    data = _batch()
    data["log_transition_ratio"] = 0.2 * torch.randn(3, 10, 1)
    data["state_value"] = torch.randn(3, 10, 1)  # no ("next", "state_value"): Monte-Carlo needs none
    out = RatioWeightedGAE(gamma=0.9, lmbda=1.0, value_network=None, monte_carlo=True)(data.clone())
    assert_monte_carlo_outputs(out, data, gamma=0.9)


def test_given_critic_params_are_detached_even_when_differentiable():
    from tests.test_ratio_gae import _batch, _critic

    critic = _critic()
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=critic, differentiable=True)
    data = _batch()
    data["log_transition_ratio"] = torch.zeros(3, 10, 1)
    params = TensorDict.from_module(critic).detach().clone().apply(lambda x: x + 0.5)
    with warnings.catch_warnings():  # preserve_module_state=None is deprecated (gone in tensordict 0.15)
        warnings.simplefilter("error", FutureWarning)
        out = est(data.clone(), params=params)
    lin = critic.module
    with torch.no_grad():
        v = data["observation"] @ (lin.weight + 0.5).T + (lin.bias + 0.5)
    torch.testing.assert_close(out["state_value"], v)
    assert not out["state_value"].requires_grad and not out["advantage"].requires_grad
    # V(s_{t+1}) with the same params when no target is given, else with the target
    with torch.no_grad():
        nv = data["next", "observation"] @ (lin.weight + 0.5).T + (lin.bias + 0.5)
        nv_target = data["next", "observation"] @ (lin.weight - 0.7).T + (lin.bias - 0.7)
    torch.testing.assert_close(out["next", "state_value"], nv)
    target = TensorDict.from_module(critic).detach().clone().apply(lambda x: x - 0.7)
    out_t = est(data.clone(), params=params, target_params=target)
    torch.testing.assert_close(out_t["state_value"], v)
    torch.testing.assert_close(out_t["next", "state_value"], nv_target)
    # the critic's own parameters are untouched, and without params the gradient flows into them
    assert isinstance(lin.weight, torch.nn.Parameter) and lin.weight.requires_grad
    assert est(data.clone())["state_value"].requires_grad


class _OptionalInputCritic(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(3, 1)

    def forward(self, obs, extra=None):
        assert extra is None
        return self.lin(obs)


def test_estimator_runs_a_critic_with_an_absent_optional_input():
    from tensordict.nn import TensorDictModule

    from tests.test_ratio_gae import _batch

    critic = TensorDictModule(_OptionalInputCritic(), ["observation", "not_in_the_data"], ["state_value"])
    data = _batch()
    data["log_transition_ratio"] = 0.3 * torch.randn(3, 10, 1)
    out = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=critic)(data.clone())
    with torch.no_grad():
        v, nv = critic.module.lin(data["observation"]), critic.module.lin(data["next", "observation"])
    torch.testing.assert_close(out["state_value"], v)
    torch.testing.assert_close(out["next", "state_value"], nv)
    data["state_value"], data["next", "state_value"] = v, nv
    ref = _ratio_gae_reference(data, 0.9, 0.8, data["log_transition_ratio"])
    torch.testing.assert_close(out["advantage"], ref.advantage)


def test_average_gae_standardises_with_a_floor_on_the_std():
    from tests.test_ratio_gae import _batch

    data = _batch()
    data["state_value"] = torch.randn(3, 10, 1)
    data["next", "state_value"] = torch.randn(3, 10, 1)
    data["log_transition_ratio"] = 0.3 * torch.randn(3, 10, 1)
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=None, average_gae=True)
    ref = _ratio_gae_reference(data, 0.9, 0.8, data["log_transition_ratio"]).advantage
    for scale in (0.3, 1e-7):  # std above and below the floor 1e-4
        d = data.clone()
        d["next", "reward"] = scale * data["next", "reward"]
        d["state_value"], d["next", "state_value"] = scale * data["state_value"], scale * data["next", "state_value"]
        a = scale * ref
        expected = (a - a.mean()) / max(float(a.std()), 1e-4)
        assert (float(a.std()) > 1e-4) == (scale == 0.3)
        torch.testing.assert_close(est(d)["advantage"], expected, rtol=1e-4, atol=1e-6)


def test_steps_to_next_obs_discounts_by_gamma_to_that_power():
    from tests.test_ratio_gae import _batch

    data = _batch()
    data["state_value"] = torch.randn(3, 10, 1)
    data["next", "state_value"] = torch.randn(3, 10, 1)
    data["log_transition_ratio"] = 0.3 * torch.randn(3, 10, 1)
    steps = torch.randint(1, 4, (3, 10, 1))
    data["steps_to_next_obs"] = steps
    out = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=None)(data.clone())
    gamma = torch.tensor(0.9) ** steps.to(torch.float32)
    ref = _ratio_gae_reference(data, gamma, 0.8, data["log_transition_ratio"])
    torch.testing.assert_close(out["advantage"], ref.advantage)
    torch.testing.assert_close(out["value_target"], ref.value_target)


def test_monte_carlo_baseline_carries_the_critics_gradient_only_when_differentiable():
    from tests.test_ratio_gae import _batch, _critic
    from torchrl_tg.objectives import ratio_weighted_return

    critic = _critic()
    data = _batch()
    data["log_transition_ratio"] = 0.2 * torch.randn(3, 10, 1)
    done = data["next", "done"]
    G, psi = ratio_weighted_return(
        0.9, data["next", "reward"], done, data["log_transition_ratio"].masked_fill(done, 0.0)
    )
    with torch.no_grad():
        v = critic(data.select("observation").clone())["state_value"]
    for differentiable in (True, False):
        est = RatioWeightedGAE(gamma=0.9, lmbda=1.0, value_network=critic, monte_carlo=True,
                               differentiable=differentiable)
        out = est(data.clone())
        torch.testing.assert_close(out["advantage"], G - v)
        torch.testing.assert_close(out["transition_advantage"], (psi - v).masked_fill(done, 0.0))
        assert out["advantage"].requires_grad is differentiable
        assert not out["transition_advantage"].requires_grad
    # without a critic, a value in the data that carries a gradient is detached too
    d = data.clone()
    d["state_value"] = v.clone().requires_grad_(True)
    out = RatioWeightedGAE(gamma=0.9, lmbda=1.0, value_network=None, monte_carlo=True)(d)
    assert not out["advantage"].requires_grad
    torch.testing.assert_close(out["advantage"], G - v)


# -- TGPPOLoss.loss_adversary (objectives/tg_loss.py) -----------------------------------------


def _prepared(collection="nominal", **kwargs):
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(actor, critic, adversary, beta=0.3, collection=collection, **kwargs)
    loss.make_value_estimator(gamma=0.9, lmbda=0.8, state_correction=True)
    data = make_batch(actor, B=3, T=6, p_done=0.3)
    loss.value_estimator(data)
    return loss, adversary, data


def test_loss_adversary_per_sample_values_and_diagnostics_in_closed_form():
    from torchrl_tg.objectives.functional import effective_sample_size

    loss, adversary, data = _prepared(reduction="none")
    out = loss.loss_adversary(data)
    with torch.no_grad():
        td = adversary(data.select(*adversary.in_keys).clone())
    lr, kl = td["log_transition_ratio"], td["transition_kl"]
    w = data["state_weight"] * (~data["next", "done"]).float()
    assert (data["state_weight"] != 1).any() and data["next", "done"].any()
    # at the collecting kernel p: w (psi p~/p + beta KL), per sample, shape [B, T]
    expected = (w * (data["transition_advantage"] * lr.exp() + 0.3 * kl)).squeeze(-1)
    assert out["loss_adversary"].shape == (3, 6)
    torch.testing.assert_close(out["loss_adversary"].detach(), expected)
    torch.testing.assert_close(out["ratio_mean"], lr.exp().mean())
    torch.testing.assert_close(out["ratio_max"], lr.exp().max())
    torch.testing.assert_close(out["kl"], kl.mean())
    torch.testing.assert_close(out["ess"], effective_sample_size(data["log_cumulative_transition_ratio"]))
    # the mean reduction: a scalar
    loss.reduction = "mean"
    torch.testing.assert_close(loss.loss_adversary(data)["loss_adversary"].detach(), expected.mean())
    # without the estimator's cumulative log-ratio the ESS falls back to the per-step ratios
    out = loss.loss_adversary(data.exclude("log_cumulative_transition_ratio"))
    torch.testing.assert_close(out["ess"], effective_sample_size(lr))
    assert float(out["ess"]) < 1


def test_loss_adversary_ess_fallback_is_one_under_adversarial_collection():
    loss, _, data = _prepared(collection="adversarial")
    out = loss.loss_adversary(data.exclude("log_cumulative_transition_ratio"))
    assert float(out["ess"]) == 1.0


@pytest.mark.parametrize(
    "collection,kwargs,needed_by",
    [("adversarial", {}, "collection='adversarial'"),
     ("nominal", {"adversary_clip_epsilon": 0.2}, "adversary_clip_epsilon")],
)
def test_loss_adversary_names_what_needs_the_stored_log_prob(collection, kwargs, needed_by):
    import re

    loss, _, data = _prepared(collection=collection, **kwargs)
    with pytest.raises(KeyError, match=re.escape(f"{needed_by} needs the batch's 'transition_log_prob'")):
        loss.loss_adversary(data.exclude("transition_log_prob"))


class _OptionalInputLinearAdversary(torch.nn.Module):
    def __init__(self, inner):
        super().__init__()
        self.inner = inner

    def forward(self, obs, action, noise, extra=None):
        assert extra is None
        return self.inner(obs, action, noise)


def test_loss_adversary_runs_an_adversary_with_an_absent_optional_input():
    from tensordict.nn import TensorDictModule

    loss, adversary, data = _prepared(reduction="none")
    expected = loss.loss_adversary(data)["loss_adversary"].detach()
    wrapped = TensorDictModule(
        _OptionalInputLinearAdversary(adversary.module),
        [*adversary.in_keys, "not_in_the_data"],
        list(adversary.out_keys),
    )
    other = TGPPOLoss(loss.actor_network, loss.critic_network, wrapped, beta=0.3, reduction="none")
    torch.testing.assert_close(other.loss_adversary(data)["loss_adversary"].detach(), expected)


def test_estimator_forwards_binding_ratio_and_state_clips():
    from tests.test_ratio_gae import _batch

    data = _batch()
    data["state_value"] = torch.randn(3, 10, 1)
    data["next", "state_value"] = torch.randn(3, 10, 1)
    data["log_transition_ratio"] = torch.randn(3, 10, 1)  # ratios well above both caps
    clips = dict(ratio_clip=1.1, state_correction=True, state_ratio_clip=1.5)
    out = RatioWeightedGAE(gamma=0.9, lmbda=0.8, value_network=None, **clips)(data.clone())
    ref = _ratio_gae_reference(data, 0.9, 0.8, data["log_transition_ratio"], **clips)
    for name in ("advantage", "value_target", "state_weight"):
        torch.testing.assert_close(out[name], getattr(ref, name), msg=name)
    assert float(out["state_weight"].max()) == pytest.approx(1.5)
    unclipped = _ratio_gae_reference(data, 0.9, 0.8, data["log_transition_ratio"], state_correction=True,
                                     state_ratio_clip=None)
    assert not torch.allclose(unclipped.advantage, ref.advantage)


def test_monte_carlo_estimator_forwards_the_clips_and_the_time_dim():
    from tests.test_ratio_gae import _batch
    from torchrl_tg.objectives import ratio_weighted_gae_terms, ratio_weighted_return

    data = _batch()
    data["log_transition_ratio"] = torch.randn(3, 10, 1)
    done = data["next", "done"]
    log_ratio = data["log_transition_ratio"].masked_fill(done, 0.0)
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.5, value_network=None, monte_carlo=True, ratio_clip=1.1,
                           state_correction=True, state_ratio_clip=1.5)
    out = est(data.clone())
    G, _ = ratio_weighted_return(0.9, data["next", "reward"], done, log_ratio, ratio_clip=1.1)
    zeros = torch.zeros_like(G)
    ref = ratio_weighted_gae_terms(0.9, 1.0, zeros, zeros, data["next", "reward"], done, done, log_ratio,
                                   ratio_clip=1.1, state_correction=True, state_ratio_clip=1.5)
    torch.testing.assert_close(out["value_target"], G)
    torch.testing.assert_close(out["state_weight"], ref.state_weight)
    assert float(out["state_weight"].max()) == pytest.approx(1.5)
    G_unclipped, _ = ratio_weighted_return(0.9, data["next", "reward"], done, log_ratio)
    assert not torch.allclose(G, G_unclipped)
    # time along dim 0
    data_t = data.clone().transpose(0, 1).contiguous()
    out_t = est(data_t, time_dim=0)
    torch.testing.assert_close(out_t["value_target"].transpose(0, 1), G)


def test_integer_beta_tensor_becomes_a_default_dtype_float_buffer():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(actor, critic, adversary, beta=torch.tensor(2))
    assert loss.beta.dtype == torch.float32 and float(loss.beta) == 2.0
    assert TGPPOLoss(actor, critic, adversary, beta=torch.tensor(0.5, dtype=torch.float64)).beta.dtype == torch.float64
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        assert TGPPOLoss(actor, critic, adversary, beta=torch.tensor(2)).beta.dtype == torch.float64
    finally:
        torch.set_default_dtype(old)


@pytest.mark.parametrize("beta", [True, "1"])
def test_beta_that_is_not_a_number_is_refused_by_name(beta):
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    with pytest.raises(ValueError, match=f"beta must be a float or a scalar tensor, got {beta!r}"):
        TGPPOLoss(actor, critic, adversary, beta=beta)


def test_make_value_estimator_takes_the_class_itself():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGACLoss(actor, critic, adversary)
    loss.make_value_estimator(RatioWeightedGAE, gamma=0.5)
    est = loss.value_estimator
    assert type(est) is RatioWeightedGAE
    assert float(est.gamma) == 0.5 and float(est.lmbda) == 0.0  # TG-AC's lambda = 0 default merged
    assert est.adversary_network is adversary




def test_adversary_with_set_keys_but_no_tensor_keys_is_checked_not_renamed():
    from tensordict.nn import TensorDictModule

    class WithSetKeys(TensorDictModule):
        calls = []

        def set_keys(self, **kwargs):
            self.calls.append(kwargs)

    inner = make_adversary()
    adversary = WithSetKeys(inner.module, list(inner.in_keys), list(inner.out_keys))
    loss = TGPPOLoss(make_actor(), make_critic(), adversary)
    with pytest.raises(KeyError, match="reads transition_kl='kl2' from the adversary"):
        loss.set_keys(transition_kl="kl2")
    assert WithSetKeys.calls == []


def test_loss_adversary_runs_the_estimator_on_a_batch_without_its_outputs():
    loss, _, data = _prepared(reduction="none")
    raw = data.exclude("advantage", "value_target", "state_weight", "transition_advantage",
                       "log_cumulative_transition_ratio", "state_value", ("next", "state_value"))
    torch.testing.assert_close(loss.loss_adversary(raw)["loss_adversary"].detach(),
                               loss.loss_adversary(data)["loss_adversary"].detach())


def test_loss_adversary_without_state_weight_or_done_weighs_every_sample_one():
    loss, adversary, data = _prepared(reduction="none")
    bare = data.exclude("state_weight", ("next", "done"), ("next", "terminated"))
    with torch.no_grad():
        td = adversary(data.select(*adversary.in_keys).clone())
    expected = (data["transition_advantage"] * td["log_transition_ratio"].exp() + 0.3 * td["transition_kl"])
    torch.testing.assert_close(loss.loss_adversary(bare)["loss_adversary"].detach(), expected.squeeze(-1))


def test_loss_adversary_honours_the_loss_mask_of_the_input():
    loss, adversary, data = _prepared(reduction="none")
    full = loss.loss_adversary(data)["loss_adversary"].detach()
    loss.loss_mask_key = "valid"
    data["valid"] = torch.rand(3, 6, 1) < 0.6
    masked = loss.loss_adversary(data)["loss_adversary"].detach()
    torch.testing.assert_close(masked, torch.where(data["valid"].squeeze(-1), full, torch.zeros_like(full)))
    assert (masked != full).any()


def test_loss_adversary_without_state_weight_masks_only_the_done_steps():
    loss, adversary, data = _prepared(reduction="none")
    with torch.no_grad():
        td = adversary(data.select(*adversary.in_keys).clone())
    valid = (~data["next", "done"]).float()
    expected = valid * (data["transition_advantage"] * td["log_transition_ratio"].exp() + 0.3 * td["transition_kl"])
    out = loss.loss_adversary(data.exclude("state_weight"))["loss_adversary"].detach()
    torch.testing.assert_close(out, expected.squeeze(-1))


def test_loss_adversary_applies_its_clip_around_the_stored_log_prob():
    from tests.test_tg_loss import perturb_
    from torchrl_tg.objectives.functional import transition_gradient_surrogate

    loss, adversary, data = _prepared(adversary_clip_epsilon=0.1, reduction="none")
    perturb_(adversary, 1.0)  # the adversary moved since the batch was prepared
    with torch.no_grad():
        td = adversary(data.select(*adversary.in_keys).clone())
    lp, lr, kl = td["transition_log_prob"], td["log_transition_ratio"], td["transition_kl"]
    w = data["state_weight"] * (~data["next", "done"]).float()
    args = (lp, lp - lr, data["transition_advantage"], w)
    clipped = transition_gradient_surrogate(*args, transition_kl=kl, beta=0.3, clip_epsilon=0.1,
                                            anchor_log_prob=data["transition_log_prob"])
    plain = transition_gradient_surrogate(*args, transition_kl=kl, beta=0.3)
    assert not torch.allclose(clipped, plain)
    out = loss.loss_adversary(data)["loss_adversary"].detach()
    torch.testing.assert_close(out, clipped.squeeze(-1))
