"""Tests of the ratio-weighted GAE functional and of the RatioWeightedGAE value estimator."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives.value import GAE
from torchrl.objectives.value.functional import (
    generalized_advantage_estimate,
    vec_generalized_advantage_estimate,
)

from torchrl_tg.objectives import (
    RATIO_WEIGHTED_GAE,
    RatioWeightedGAE,
    ratio_weighted_gae,
    ratio_weighted_gae_loop,
    ratio_weighted_gae_terms,
    ratio_weighted_return,
)


def _random_inputs(shape, p_done=0.25, dtype=torch.float64, log_ratio_scale=0.5):
    v, nv, r = torch.randn(3, *shape, dtype=dtype)
    done = torch.rand(shape) < p_done
    terminated = done & (torch.rand(shape) < 0.5)
    log_ratio = log_ratio_scale * torch.randn(shape, dtype=dtype)
    return v, nv, r, done, terminated, log_ratio


SHAPES = [(9, 1), (3, 9, 1), (2, 3, 9, 1)]


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize(
    "ratio_clip,state_correction,state_ratio_clip",
    [(None, False, 2.0), (None, True, None), (1.5, True, 2.0), (0.7, True, 0.5)],
)
@pytest.mark.parametrize("lmbda", [0.0, 0.8, 1.0])
def test_vectorised_matches_loop(shape, ratio_clip, state_correction, state_ratio_clip, lmbda):
    v, nv, r, done, term, lr = _random_inputs(shape)
    kw = dict(
        ratio_clip=ratio_clip, state_correction=state_correction, state_ratio_clip=state_ratio_clip
    )
    ref = ratio_weighted_gae_loop(0.93, lmbda, v, nv, r, done, term, lr, **kw)
    out = ratio_weighted_gae_terms(0.93, lmbda, v, nv, r, done, term, lr, **kw)
    for name, a, b in zip(ref._fields, ref, out, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-10, msg=name)
    # the public wrapper returns the same tensors
    res = ratio_weighted_gae(0.93, lmbda, v, nv, r, done, term, lr, **kw)
    assert len(res) == (3 if state_correction else 2)
    torch.testing.assert_close(res[0], out.advantage)
    torch.testing.assert_close(res[1], out.value_target)


def test_long_horizon_float32_matches_loop():
    # T = 300 exercises many doubling steps; float32 like real training data
    v, nv, r, done, term, lr = _random_inputs(
        (2, 300, 1), p_done=0.02, dtype=torch.float32, log_ratio_scale=0.1
    )
    ref = ratio_weighted_gae_terms(
        0.99,
        0.95,
        *(t.double() if t.is_floating_point() else t for t in (v, nv, r, done, term, lr)),
    )
    out = ratio_weighted_gae_terms(0.99, 0.95, v, nv, r, done, term, lr)
    torch.testing.assert_close(out.advantage, ref.advantage.float(), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("gamma,lmbda", [(0.99, 0.95), (0.9, 0.0), (0.5, 1.0)])
def test_unit_ratios_reproduce_torchrl_gae(shape, gamma, lmbda):
    v, nv, r, done, term, _ = _random_inputs(shape)
    zeros = torch.zeros_like(v)
    adv, target = ratio_weighted_gae(gamma, lmbda, v, nv, r, done, term, zeros)
    # float64 scalars: torchrl multiplies python floats with integer masks, which gives float32
    g, lm = torch.tensor(gamma, dtype=torch.float64), torch.tensor(lmbda, dtype=torch.float64)
    ref_adv, ref_target = generalized_advantage_estimate(g, lm, v, nv, r, done, term)
    torch.testing.assert_close(adv, ref_adv, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(target, ref_target, rtol=1e-12, atol=1e-12)
    if lmbda > 0:  # torchrl 0.14's fast vectorised GAE fails on lmbda = 0
        vec_adv, _ = vec_generalized_advantage_estimate(gamma, lmbda, v, nv, r, done, term)
        torch.testing.assert_close(adv, vec_adv, rtol=1e-6, atol=1e-6)
    out = ratio_weighted_gae_terms(gamma, lmbda, v, nv, r, done, term, zeros, state_correction=True)
    torch.testing.assert_close(out.transition_advantage, out.advantage)
    assert torch.equal(out.state_weight, torch.ones_like(v))


def test_time_dim():
    v, nv, r, done, term, lr = _random_inputs((3, 9, 1))
    out = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True)
    tr = [t.transpose(0, 1) for t in (v, nv, r, done, term, lr)]
    out_t = ratio_weighted_gae_terms(0.9, 0.8, *tr, state_correction=True, time_dim=0)
    for a, b in zip(out, out_t, strict=True):
        torch.testing.assert_close(b.transpose(0, 1), a)


@pytest.mark.parametrize("c", [0.5, 1.0, 1.3])
def test_constant_ratio_closed_form(c):
    # V = 0, reward r, no dones: delta = r and A_t = sum_{k<n} (gamma lambda)^k c^{k+1} r, n = T - t
    T, gamma, lmbda, r = 12, 0.9, 0.8, 0.7
    zeros = torch.zeros(T, 1, dtype=torch.float64)
    reward = torch.full((T, 1), r, dtype=torch.float64)
    done = torch.zeros(T, 1, dtype=torch.bool)
    log_ratio = torch.full((T, 1), math.log(c), dtype=torch.float64)
    out = ratio_weighted_gae_terms(
        gamma,
        lmbda,
        zeros,
        zeros,
        reward,
        done,
        done,
        log_ratio,
        state_correction=True,
        state_ratio_clip=None,
    )
    q = gamma * lmbda * c
    n = torch.arange(T, 0, -1, dtype=torch.float64).unsqueeze(-1)
    torch.testing.assert_close(out.advantage, c * r * (1 - q**n) / (1 - q))
    torch.testing.assert_close(out.transition_advantage, r * (1 - q**n) / (1 - q))
    torch.testing.assert_close(
        out.state_weight, c ** torch.arange(T, dtype=torch.float64).unsqueeze(-1)
    )
    torch.testing.assert_close(
        out.log_cumulative_ratio, math.log(c) * (torch.arange(T) + 1.0).double().unsqueeze(-1)
    )


def _three_step(terminated_at_1=False):
    v = torch.tensor([[1.0], [2.0], [3.0]], dtype=torch.float64)
    nv = torch.tensor([[2.0], [3.0], [4.0]], dtype=torch.float64)
    r = torch.tensor([[1.0], [0.0], [2.0]], dtype=torch.float64)
    done = torch.tensor([[False], [terminated_at_1], [False]])
    log_ratio = torch.tensor([[2.0], [0.5], [1.0]], dtype=torch.float64).log()
    return v, nv, r, done, done.clone(), log_ratio


def test_three_step_by_hand():
    # gamma = 0.5, lambda = 1, rho = (2, 0.5, 1):
    # delta = (1 + 1 - 1, 0 + 1.5 - 2, 2 + 2 - 3) = (1, -0.5, 1)
    # A_2 = 1;  A_1 = 0.5 (-0.5 + 0.5 * 1) = 0;  A_0 = 2 (1 + 0.5 * 0) = 2
    out = ratio_weighted_gae_terms(
        0.5, 1.0, *_three_step(), state_correction=True, state_ratio_clip=None
    )
    torch.testing.assert_close(
        out.advantage.squeeze(-1), torch.tensor([2.0, 0.0, 1.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.value_target.squeeze(-1), torch.tensor([3.0, 2.0, 4.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.transition_advantage.squeeze(-1), torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.state_weight.squeeze(-1), torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64)
    )
    # the same with s_2 terminal: the done step's ratio is 1 (masked by the estimator: no noise
    # on a done step), delta_1 = -2, A_1 = 1 * -2 = -2 (no trace past the end),
    # A_0 = 2 (1 + 0.5 * -2) = 0, and the next episode's first step has state weight 1
    out = ratio_weighted_gae_terms(
        0.5, 1.0, *_three_step(True), state_correction=True, state_ratio_clip=None
    )
    torch.testing.assert_close(
        out.advantage.squeeze(-1), torch.tensor([0.0, -2.0, 1.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.state_weight.squeeze(-1), torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.log_cumulative_ratio.squeeze(-1).exp(),
        torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64),
    )


@pytest.mark.parametrize("fn", [ratio_weighted_gae_terms, ratio_weighted_gae_loop])
def test_done_steps_are_masked_by_the_estimator(fn):
    """The caller need not mask: a log-ratio on a done step is ignored (rho = 1 there)."""
    v, nv, r, done, term, lr = _random_inputs((3, 9, 1), log_ratio_scale=1.0)
    assert done.any() and (lr[done] != 0).all()
    out = fn(0.9, 0.8, v, nv, r, done, term, lr, state_correction=True)
    ref = fn(0.9, 0.8, v, nv, r, done, term, lr.masked_fill(done, 0.0), state_correction=True)
    for a, b in zip(out, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # any value on the done steps gives the same numbers
    shifted = fn(0.9, 0.8, v, nv, r, done, term, lr + 5 * done, state_correction=True)
    torch.testing.assert_close(shifted.advantage, out.advantage, rtol=0, atol=0)


def test_terminated_and_log_ratio_are_optional():
    v, nv, r, done, _, lr = _random_inputs((2, 6, 1), log_ratio_scale=1.0)
    full = ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, done, lr)
    for a, b in zip(ratio_weighted_gae_terms(0.9, 0.8, v, nv, r, done, log_ratio=lr), full, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    adv, target = ratio_weighted_gae(0.9, 0.8, v, nv, r, done)  # no ratios: plain GAE
    ref, ref_target = generalized_advantage_estimate(0.9, 0.8, v, nv, r, done, done)
    torch.testing.assert_close(adv, ref)
    torch.testing.assert_close(target, ref_target)
    loop = ratio_weighted_gae_loop(0.9, 0.8, v, nv, r, done)
    torch.testing.assert_close(loop.advantage, ref)


def test_truncation():
    # ratio_clip = 1: rho = (1, 0.5, 1), A_1 = 0, A_0 = 1 * (1 + 0) = 1
    out = ratio_weighted_gae_terms(
        0.5, 1.0, *_three_step(), ratio_clip=1.0, state_correction=True, state_ratio_clip=1.5
    )
    torch.testing.assert_close(
        out.advantage.squeeze(-1), torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    )
    torch.testing.assert_close(
        out.state_weight.squeeze(-1), torch.tensor([1.0, 1.5, 1.0], dtype=torch.float64)
    )
    # truncation == clamping the log-ratio in the advantage
    v, nv, r, done, term, lr = _random_inputs((4, 10, 1), log_ratio_scale=1.0)
    a = ratio_weighted_gae_terms(0.9, 0.9, v, nv, r, done, term, lr, ratio_clip=1.2)
    b = ratio_weighted_gae_terms(0.9, 0.9, v, nv, r, done, term, lr.clamp_max(math.log(1.2)))
    torch.testing.assert_close(a.advantage, b.advantage)
    w = ratio_weighted_gae_terms(
        0.9, 0.9, v, nv, r, done, term, lr, state_correction=True, state_ratio_clip=1.2
    ).state_weight
    assert w.max() <= 1.2 + 1e-12


def test_state_weight_resets_at_episode_start():
    T = 8
    log_ratio = torch.full((T, 1), math.log(1.5), dtype=torch.float64)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[2] = True  # truncated (not terminated): the next step starts a new episode
    zeros = torch.zeros_like(log_ratio)
    out = ratio_weighted_gae_terms(
        0.9,
        0.9,
        zeros,
        zeros,
        zeros,
        done,
        torch.zeros_like(done),
        log_ratio,
        state_correction=True,
        state_ratio_clip=None,
    )
    expected = torch.tensor([1, 1.5, 1.5**2, 1, 1.5, 1.5**2, 1.5**3, 1.5**4], dtype=torch.float64)
    torch.testing.assert_close(out.state_weight.squeeze(-1), expected)


def test_ratio_weighted_return_is_eq_3_11():
    T, gamma = 6, 0.8
    r = torch.randn(2, T, 1, dtype=torch.float64)
    lr = 0.3 * torch.randn(2, T, 1, dtype=torch.float64)
    done = torch.zeros(2, T, 1, dtype=torch.bool)
    done[0, 2] = True
    G, psi = ratio_weighted_return(gamma, r, done, lr)
    rho = lr.masked_fill(done, 0.0).exp()  # no noise on the done step: its ratio is 1
    for b, t in itertools.product(range(2), range(T)):
        end = 3 if (b == 0 and t <= 2) else T
        g, W = 0.0, 1.0
        for tp in range(t, end):
            W = W * rho[b, tp, 0]
            g = g + gamma ** (tp - t) * W * r[b, tp, 0]
        torch.testing.assert_close(G[b, t, 0], torch.as_tensor(g, dtype=torch.float64))
        torch.testing.assert_close(psi[b, t, 0] * rho[b, t, 0], G[b, t, 0])


def test_expectation_equals_gae_under_perturbed_kernel():
    """E_p[w_t A_t] = E_p~[GAE_t] exactly (state weight x ratio-weighted GAE), enumerating paths.

    A 3-step chain s_{t+1} = (s_t + k_t) mod 4 with 3 noise outcomes k; arbitrary critic. Both sides
    are computed by enumerating the 27 paths, so this checks the estimator's (un)biasedness claim.
    """
    T, K, S, gamma, lmbda = 3, 3, 4, 0.9, 0.7
    p = torch.tensor([0.5, 0.3, 0.2], dtype=torch.float64)
    q = torch.tensor([0.2, 0.3, 0.5], dtype=torch.float64)  # p~
    V = torch.randn(S, dtype=torch.float64)
    R = torch.randn(S, K, dtype=torch.float64)
    paths = torch.tensor(list(itertools.product(range(K), repeat=T)))  # [27, T]
    s = torch.zeros(len(paths), T + 1, dtype=torch.long)
    for t in range(T):
        s[:, t + 1] = (s[:, t] + paths[:, t]) % S
    v = V[s[:, :-1]].unsqueeze(-1)
    nv = V[s[:, 1:]].unsqueeze(-1)
    r = R[s[:, :-1], paths].unsqueeze(-1)
    done = torch.zeros(len(paths), T, 1, dtype=torch.bool)
    log_ratio = (q.log() - p.log())[paths].unsqueeze(-1)
    prob_p = p[paths].prod(-1)
    prob_q = q[paths].prod(-1)
    rw = ratio_weighted_gae_terms(
        gamma, lmbda, v, nv, r, done, done, log_ratio, state_correction=True, state_ratio_clip=None
    )
    plain, _ = generalized_advantage_estimate(
        torch.tensor(gamma, dtype=torch.float64),
        torch.tensor(lmbda, dtype=torch.float64),
        v,
        nv,
        r,
        done,
        done,
    )
    # t = 0 needs no state weight; later steps need w_t = prod_{i<t} rho_i for the law of s_t
    lhs = (prob_p[:, None] * rw.state_weight[..., 0] * rw.advantage[..., 0]).sum(0)
    rhs = (prob_q[:, None] * plain[..., 0]).sum(0)
    torch.testing.assert_close(lhs, rhs)
    # the state weight reweights the state distribution: E_p[w_t f(s_t)] = E_p~[f(s_t)]
    f = torch.randn(S, dtype=torch.float64)[s[:, :-1]]
    torch.testing.assert_close(
        (prob_p[:, None] * rw.state_weight[..., 0] * f).sum(0), (prob_q[:, None] * f).sum(0)
    )


# ------------------------------------------------------------------------------------------------
# the value estimator


class TableAdversary(torch.nn.Module):
    """Per-state categorical over K noise cells (state = argmax of the observation)."""

    def __init__(self, num_states=3, K=3):
        super().__init__()
        self.nominal_logits = torch.nn.Parameter(torch.randn(num_states, K), requires_grad=False)
        self.delta = torch.nn.Parameter(0.5 * torch.randn(num_states, K))

    def forward(self, obs, noise):
        s = obs.argmax(-1)
        logp = (self.nominal_logits[s] + self.delta[s]).log_softmax(-1)
        logq = self.nominal_logits[s].log_softmax(-1)
        k = noise.long()
        lp = logp.gather(-1, k)
        kl = (logp.exp() * (logp - logq)).sum(-1, keepdim=True)
        return lp, lp - logq.gather(-1, k), kl


def _adversary():
    return TensorDictModule(
        TableAdversary(),
        ["observation", ("next", "transition_noise")],
        ["transition_log_prob", "log_transition_ratio", "transition_kl"],
    )


def _batch(B=3, T=10):
    done = torch.rand(B, T, 1) < 0.2
    return TensorDict(
        {
            "observation": torch.randn(B, T, 3),
            "next": {
                "observation": torch.randn(B, T, 3),
                "reward": torch.randn(B, T, 1),
                "done": done,
                "terminated": done & (torch.rand(B, T, 1) < 0.5),
                "transition_noise": torch.randint(3, (B, T, 1)),
            },
        },
        [B, T],
    )


def _critic():
    return TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["state_value"])


def test_estimator_unit_ratio_equals_torchrl_gae():
    critic = _critic()
    data = _batch()
    data["log_transition_ratio"] = torch.zeros(3, 10, 1)
    ours = RatioWeightedGAE(gamma=0.95, lmbda=0.9, value_network=critic)(data.clone())
    ref = GAE(gamma=0.95, lmbda=0.9, value_network=critic)(data.clone())
    torch.testing.assert_close(ours["advantage"], ref["advantage"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ours["value_target"], ref["value_target"], rtol=1e-5, atol=1e-5)
    assert not ours["advantage"].requires_grad
    assert torch.equal(ours["state_weight"], torch.ones(3, 10, 1))


def test_estimator_runs_adversary_and_matches_functional():
    critic, adversary = _critic(), _adversary()
    est = RatioWeightedGAE(
        gamma=0.9,
        lmbda=0.8,
        value_network=critic,
        adversary_network=adversary,
        state_correction=True,
        ratio_clip=3.0,
    )
    data = est(_batch())
    assert not data["log_transition_ratio"].requires_grad
    with torch.no_grad():
        v = critic(data.select("observation").clone())["state_value"]
        nv = critic(data["next"].select("observation").clone())["state_value"]
    ref = ratio_weighted_gae_terms(
        0.9,
        0.8,
        v,
        nv,
        data["next", "reward"],
        data["next", "done"],
        data["next", "terminated"],
        # the estimator treats done steps as noise-free (docs/CONTRACTS.md): ratio 1 there
        data["log_transition_ratio"].masked_fill(data["next", "done"], 0.0),
        ratio_clip=3.0,
        state_correction=True,
    )
    for name in ("advantage", "value_target", "state_weight"):
        torch.testing.assert_close(data[name], getattr(ref, name), msg=name)
    torch.testing.assert_close(
        data["transition_advantage"], ref.transition_advantage.masked_fill(data["next", "done"], 0.0)
    )
    torch.testing.assert_close(data["log_cumulative_transition_ratio"], ref.log_cumulative_ratio)
    # the key is present now: the adversary is not run again unless asked
    with torch.no_grad():
        adversary.module.delta.add_(1.0)
    old = data["log_transition_ratio"].clone()
    est(data)
    assert torch.equal(data["log_transition_ratio"], old)
    est.rerun_adversary = True
    est(data)
    assert not torch.equal(data["log_transition_ratio"], old)


def test_estimator_adversarial_mode_ignores_ratios():
    critic, adversary = _critic(), _adversary()
    data = _batch()
    ours = RatioWeightedGAE(
        gamma=0.9,
        lmbda=0.8,
        value_network=critic,
        adversary_network=adversary,
        collection="adversarial",
    )(data.clone())
    ref = GAE(gamma=0.9, lmbda=0.8, value_network=critic)(data.clone())
    torch.testing.assert_close(ours["advantage"], ref["advantage"], rtol=1e-5, atol=1e-5)
    assert "transition_log_prob" in ours.keys()  # recorded for the adversary's behaviour prob
    assert not torch.equal(ours["log_transition_ratio"], torch.zeros(3, 10, 1))


def assert_monte_carlo_outputs(out, data, *, gamma: float) -> torch.Tensor:
    """``out`` of a Monte-Carlo ``RatioWeightedGAE`` equals the loop reference on ``data``: the
    ratio-weighted return, its advantage over ``data``'s V(s_t), and the transition advantage.
    Returns the reference return."""
    done = data["next", "done"]
    G, psi = ratio_weighted_return(
        gamma, data["next", "reward"], done, data["log_transition_ratio"].masked_fill(done, 0.0)
    )
    v = data["state_value"]
    torch.testing.assert_close(out["value_target"], G)
    torch.testing.assert_close(out["advantage"], G - v)
    torch.testing.assert_close(out["transition_advantage"], (psi - v).masked_fill(done, 0.0))
    return G


def test_estimator_monte_carlo_mode():
    critic = _critic()
    data = _batch()
    data["log_transition_ratio"] = 0.2 * torch.randn(3, 10, 1)
    out = RatioWeightedGAE(gamma=0.9, lmbda=0.5, value_network=critic, monte_carlo=True)(data)
    G = assert_monte_carlo_outputs(out, data, gamma=0.9)
    # without a critic the baseline is 0
    out = RatioWeightedGAE(gamma=0.9, lmbda=1.0, value_network=None, monte_carlo=True)(
        data.exclude("state_value")
    )
    torch.testing.assert_close(out["advantage"], G)


def test_estimator_keys_and_validation():
    est = RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=_critic())
    est.set_keys(state_weight="w", advantage="adv")
    assert est.tensor_keys.state_weight == "w" and est.tensor_keys.advantage == "adv"
    assert est.tensor_keys.value_target == "value_target"
    with pytest.raises(KeyError, match="not an accepted"):
        est.set_keys(not_a_key="x")
    data = _batch()
    data["log_transition_ratio"] = torch.zeros(3, 10, 1)
    out = est(data)
    assert "w" in out.keys() and "adv" in out.keys()
    with pytest.raises(ValueError, match="collection"):
        RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=None, collection="bogus")
    with pytest.raises(ValueError, match="ratio_clip"):
        RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=None, ratio_clip=0.0)
    from torchrl.objectives.utils import get_value_estimator_entry

    assert get_value_estimator_entry(RATIO_WEIGHTED_GAE).cls is RatioWeightedGAE
