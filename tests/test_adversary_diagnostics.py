"""The adversary's size diagnostics and the low-ESS warning, against hand computations."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_tg.modules import make_transition_adversary
from torchrl_tg.objectives.diagnostics import (
    adversary_diagnostics,
    cell_mean_offsets,
    estimator_horizon,
    horizon_log_products,
    max_shift_sigma,
)
from torchrl_tg.training.adversary_hooks import AdversaryDiagnosticsHook, LowESSWarning

K = 3
ADV = make_transition_adversary(2, 1, velocity_dim=2, std=0.1, num_sigma_points=K)


def _batch(kl, done, logits=None, log_ratio=None, reward=None):
    t = len(kl)
    done = torch.tensor(done).view(1, t, 1)
    td = TensorDict(batch_size=[1, t])
    td["transition_kl"] = torch.tensor(kl, dtype=torch.float32).view(1, t, 1)
    td["transition_logits"] = (torch.zeros(1, t, 2, K) if logits is None else logits)
    td["log_transition_ratio"] = (torch.zeros(1, t, 1) if log_ratio is None
                                  else torch.tensor(log_ratio, dtype=torch.float32).view(1, t, 1))
    td["next", "done"] = done
    td["next", "reward"] = torch.ones(1, t, 1) if reward is None else torch.tensor(reward).view(1, t, 1)
    return td


def test_kl_statistics_exclude_done_steps():
    kl = [0.1, 0.4, 9.0, 0.2, 0.3]  # the 9.0 sits on a done step: excluded
    m = adversary_diagnostics(_batch(kl, [False, False, True, False, False]), ADV, gamma=0.9, lmbda=0.9)
    assert m["adversary/kl_mean"] == pytest.approx(0.25)
    assert m["adversary/kl_median"] == pytest.approx(0.25)  # of 0.1, 0.2, 0.3, 0.4
    assert m["adversary/kl_p90"] == pytest.approx(0.37)  # linear interpolation: 0.3 + 0.7 * 0.1
    assert m["adversary/kl_max"] == pytest.approx(0.4)


def test_cell_means_match_the_truncated_gaussian():
    z = torch.randn(2_000_000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    b = 0.5 * math.sqrt(2 * math.log(2))  # the K = 3 boundary in units of std
    mc = torch.stack([z[z <= -b].mean(), z[(z > -b) & (z <= b)].mean(), z[z > b].mean()])
    assert torch.allclose(cell_mean_offsets(3), mc, atol=3e-3)
    # all mass on the outer cell of K = 9: the inverse Mills ratio at 3.5 sqrt(2 ln 2)
    a = 3.5 * math.sqrt(2 * math.log(2))
    mills = math.exp(-a * a / 2) / math.sqrt(2 * math.pi) / (0.5 * math.erfc(a / math.sqrt(2)))
    assert max_shift_sigma(9) == pytest.approx(mills, rel=1e-9)
    assert 4.3 < max_shift_sigma(9) < 4.4
    assert max_shift_sigma(9, "thesis") == pytest.approx(4 * math.sqrt(2 * math.log(2)))


def test_noise_shift_in_units_of_sigma():
    w = torch.tensor([[0.2, 0.5, 0.3], [1.0, 1e-12, 1e-12]])  # dim 0: mixed, dim 1: lower cell
    logits = w.log().expand(1, 2, 2, K).clone()
    m = adversary_diagnostics(_batch([0.0, 0.0], [False, False], logits=logits), ADV, gamma=0.9, lmbda=0.9)
    c = float(cell_mean_offsets(K)[-1])
    assert m["adversary/shift_sigma_d0"] == pytest.approx(0.1 * c, rel=1e-6)
    assert m["adversary/shift_sigma_d1"] == pytest.approx(-c, rel=1e-6)
    assert m["adversary/shift_sigma_abs"] == pytest.approx((0.1 * c + c) / 2, rel=1e-6)
    assert m["adversary/shift_sigma_max"] == pytest.approx(c, rel=1e-6)


def test_horizon_products_and_ess_by_hand():
    lr = [math.log(2.0), math.log(0.5), math.log(4.0), 0.0]
    done = [False, False, False, True]
    m = adversary_diagnostics(_batch([0.0] * 4, done, log_ratio=lr), ADV, gamma=0.5, lmbda=1.0)
    # gamma lambda = 0.5: H = 2; W_0 = 2 * 0.5, W_1 = 0.5 * 4, W_2 = 4 * 1 (done: ratio 1), W_3 = 1
    w = torch.tensor([1.0, 2.0, 4.0, 1.0], dtype=torch.float64)
    assert estimator_horizon(0.5, 1.0) == 2
    assert m["adversary/ess_horizon"] == pytest.approx(float(w.sum() ** 2 / (4 * (w**2).sum())))
    assert m["adversary/ratio_sq_horizon"] == pytest.approx(float((w**2).mean()))
    # the estimator's truncation is applied per step
    clipped = horizon_log_products(torch.tensor(lr).view(4, 1), torch.tensor(done).view(4, 1), 2,
                                   ratio_clip=1.5).exp().view(-1)
    assert torch.allclose(clipped, torch.tensor([0.75, 0.75, 1.5, 1.0], dtype=torch.float64))


def test_return_under_p_and_p_tilde_by_hand():
    # rho = 2 on both steps before the done (whose ratio is 1); gamma 0.5; a step after the done
    # starts an episode that does not end in the batch: excluded
    lr = [math.log(2.0), math.log(2.0), 0.0, math.log(2.0)]
    done = [False, False, True, False]
    b = _batch([0.0] * 4, done, log_ratio=lr)
    m = adversary_diagnostics(b, ADV, gamma=0.5, lmbda=0.0)
    # nominal G: 1 + .5 + .25, 1 + .5, 1; under p~: 2 + .5 * 4 + .25 * 4, 2 + .5 * 2, 1
    assert m["adversary/return_nominal"] == pytest.approx((1.75 + 1.5 + 1.0) / 3)
    assert m["adversary/return_adversarial"] == pytest.approx((5.0 + 3.0 + 1.0) / 3)
    assert m["adversary/return_gap"] == pytest.approx((1.75 + 1.5 + 1.0 - 9.0) / 3)
    # adversarial collection: the data are p~'s, p's return is weighted by 1 / rho
    m = adversary_diagnostics(b, ADV, gamma=0.5, lmbda=0.0, collection="adversarial")
    assert m["adversary/return_adversarial"] == pytest.approx((1.75 + 1.5 + 1.0) / 3)
    assert m["adversary/return_nominal"] == pytest.approx((0.6875 + 0.75 + 1.0) / 3)
    assert m["adversary/ess_horizon"] == pytest.approx(1.0)  # no ratios in the agent's estimate
    # ... but p's return is weighted, by 1 / rho: its weights' ESS over the horizon (H = 1 at
    # gamma lambda = 0: the per-step weights 1/2, 1/2, 1, 1/2)
    w = torch.tensor([0.5, 0.5, 1.0, 0.5], dtype=torch.float64)
    assert m["adversary/return_weight_ess"] == pytest.approx(float(w.sum() ** 2 / (4 * (w**2).sum())))


def test_low_ess_warning_fires_once_with_advice():
    hook = AdversaryDiagnosticsHook(ADV, beta=torch.tensor(0.3), gamma=0.99, lmbda=0.95, ess_warning=0.2)
    lr = [8.0] + [0.0] * 19  # one sample carries all the weight
    batch = _batch([0.0] * 20, [False] * 20, log_ratio=lr)
    hook.on_batch(batch)
    with pytest.warns(LowESSWarning) as record:
        m = hook(None)
    text = str(record[0].message)
    assert "adversary.ratio_clip=1.5" in text and "collection=adversarial" in text and "kl_target" in text
    assert m["adversary/low_ess"] == 1.0 and m["adversary/beta"] == pytest.approx(0.3)
    assert m["adversary/ess_horizon"] < 0.2
    hook.on_batch(batch)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hook(None)  # warned already: silent
    healthy = AdversaryDiagnosticsHook(ADV, gamma=0.99, lmbda=0.95, ess_warning=0.2)
    healthy.on_batch(_batch([0.0] * 20, [False] * 20))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert healthy(None)["adversary/low_ess"] == 0.0


def test_hook_uses_the_unscaled_reward():
    hook = AdversaryDiagnosticsHook(ADV, gamma=0.5, lmbda=0.0, ess_warning=None)
    batch = _batch([0.0] * 2, [False, True], reward=[[1.0], [1.0]])
    hook.on_batch(batch)
    batch["next", "reward"] = batch["next", "reward"] * 100  # what the trainer's reward scaler does
    assert hook(None)["adversary/return_nominal"] == pytest.approx((1.5 + 1.0) / 2)
