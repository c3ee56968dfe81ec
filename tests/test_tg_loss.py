"""Tests of TGPPOLoss / TGACLoss / TGPGLoss, including the transition-gradient unbiasedness check."""

from __future__ import annotations

import importlib.util
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import (
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
)
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.utils import ValueEstimators

from torchrl_tg.objectives import (
    RatioWeightedGAE,
    TGACLoss,
    TGPGLoss,
    TGPPOLoss,
    ratio_weighted_gae_terms,
)

OBS, ACT, K = 3, 2, 3
GAMMA, LMBDA = 0.9, 0.8


class LinearAdversary(torch.nn.Module):
    """Categorical over K noise cells: logits = nominal + Linear([obs, onehot(action)]).

    With ``nominal=True`` the linear layer is zero, so the logits *are* the nominal logits and
    the log-ratio is exactly 0.
    """

    def __init__(self, nominal: bool = False):
        super().__init__()
        self.register_buffer("nominal_logits", torch.tensor([0.3, -0.2, 0.6]))
        self.linear = torch.nn.Linear(OBS + ACT, K)
        if nominal:
            torch.nn.init.zeros_(self.linear.weight)
            torch.nn.init.zeros_(self.linear.bias)

    def forward(self, obs, action, noise):
        x = torch.cat([obs, torch.nn.functional.one_hot(action.long(), ACT).to(obs.dtype)], -1)
        logp = (self.nominal_logits + self.linear(x)).log_softmax(-1)
        logq = self.nominal_logits.expand_as(logp).log_softmax(-1)
        k = noise.long()
        lp = logp.gather(-1, k)
        kl = (logp.exp() * (logp - logq)).sum(-1, keepdim=True)
        return lp, lp - logq.gather(-1, k), kl


def make_adversary(nominal=False):
    return TensorDictModule(
        LinearAdversary(nominal),
        ["observation", "action", ("next", "transition_noise")],
        ["transition_log_prob", "log_transition_ratio", "transition_kl"],
    )


def make_actor():
    return ProbabilisticTensorDictSequential(
        TensorDictModule(torch.nn.Linear(OBS, ACT), ["observation"], ["logits"]),
        ProbabilisticTensorDictModule(
            ["logits"],
            ["action"],
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
        ),
    )


def make_critic():
    return TensorDictModule(torch.nn.Linear(OBS, 1), ["observation"], ["state_value"])


def make_batch(actor, B=4, T=12, p_done=0.15):
    data = TensorDict({"observation": torch.randn(B, T, OBS)}, [B, T])
    with torch.no_grad():
        data = actor(data)
    done = torch.rand(B, T, 1) < p_done
    data["next"] = TensorDict(
        {
            "observation": torch.randn(B, T, OBS),
            "reward": torch.randn(B, T, 1),
            "done": done,
            "terminated": done & (torch.rand(B, T, 1) < 0.5),
            "transition_noise": torch.randint(K, (B, T, 1)),
        },
        [B, T],
    )
    return data


def perturb_(module, scale=0.3):
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn_like(p))


def grads(loss, params):
    return torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)


def test_nominal_adversary_agent_part_equals_clip_ppo():
    actor, critic = make_actor(), make_critic()
    data = make_batch(actor)
    perturb_(actor)  # the policy moved since collection: non-trivial PPO ratios and clipping
    opts = dict(
        clip_epsilon=0.2,
        entropy_bonus=True,
        entropy_coeff=0.01,
        critic_coeff=0.5,
        loss_critic_type="l2",
        normalize_advantage=True,
    )
    ref = ClipPPOLoss(actor, critic, **opts)
    ref.make_value_estimator(ValueEstimators.GAE, gamma=GAMMA, lmbda=LMBDA)
    tg = TGPPOLoss(actor, critic, make_adversary(nominal=True), beta=0.3, **opts)
    tg.make_value_estimator(gamma=GAMMA, lmbda=LMBDA, state_correction=True)
    out_ref, out_tg = ref(data.clone()), tg(data.clone())
    assert float(out_tg["ratio_mean"]) == 1.0 and float(out_tg["ratio_max"]) == 1.0
    assert float(out_tg["ess"]) == pytest.approx(1.0) and abs(float(out_tg["kl"])) < 1e-7
    assert float(out_ref["clip_fraction"]) > 0
    for key in (
        "loss_objective",
        "loss_critic",
        "loss_entropy",
        "clip_fraction",
        "entropy",
        "kl_approx",
        "ESS",
    ):
        torch.testing.assert_close(out_tg[key], out_ref[key], rtol=1e-5, atol=1e-6, msg=key)
    params = list(actor.parameters()) + list(critic.parameters())
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        for g_tg, g_ref in zip(
            grads(out_tg[key], params), grads(out_ref[key], params), strict=True
        ):
            torch.testing.assert_close(g_tg, g_ref, rtol=1e-5, atol=1e-6, msg=key)


def test_players_do_not_backprop_into_each_other():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(actor, critic, adversary, entropy_coeff=0.01)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA, state_correction=True)
    data = make_batch(actor)
    loss.value_estimator(data)
    out = loss(data.reshape(-1))
    agent, adv = loss.agent_parameters(), loss.adversary_parameters()
    assert {id(p) for p in agent}.isdisjoint({id(p) for p in adv})
    assert {id(p) for p in agent} == {id(p) for p in [*actor.parameters(), *critic.parameters()]}
    agent_loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    assert all(g is None for g in grads(agent_loss, adv))
    assert all(g is None for g in grads(out["loss_adversary"], agent))
    assert all(g is not None and g.abs().sum() > 0 for g in grads(out["loss_adversary"], adv))
    assert all(g is not None for g in grads(agent_loss, agent))
    for key, value in out.items():
        if not key.startswith("loss_"):
            assert not value.requires_grad, key
    assert 0 < float(out["ess"]) <= 1 and float(out["kl"]) > 0


def test_keys_and_validation():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(actor, critic, adversary)
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(not_a_key="x")
    loss.set_keys(transition_advantage="psi", state_weight="w")
    est = loss.value_estimator
    assert isinstance(est, RatioWeightedGAE)
    assert est.tensor_keys.transition_advantage == "psi" and est.tensor_keys.state_weight == "w"
    assert est.adversary_network is adversary and est.collection == "nominal"
    data = make_batch(actor)
    loss(data)  # runs the estimator inside, writes under the renamed keys on its copy
    est(data)
    assert "psi" in data.keys() and "w" in data.keys()
    assert "loss_adversary" in loss.out_keys and ("next", "transition_noise") in loss.in_keys
    with pytest.raises(ValueError, match="collection"):
        TGPPOLoss(actor, critic, adversary, collection="bogus")
    with pytest.raises(ValueError, match="beta"):
        TGPPOLoss(actor, critic, adversary, beta=-1.0)
    loss.beta = 0.5  # schedulable buffer
    assert float(loss.beta) == 0.5
    # plain TorchRL estimators plug in too (they ignore the ratios)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=GAMMA, lmbda=LMBDA)
    assert type(loss.value_estimator).__name__ == "GAE"
    # no adversary: the nominal baseline through the same code path
    base = TGPPOLoss(actor, critic)
    assert "loss_adversary" not in base(make_batch(actor)).keys()


def test_adversarial_collection():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(
        actor, critic, adversary, collection="adversarial", normalize_advantage=False, beta=0.2
    )
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    ref = ClipPPOLoss(actor, critic, entropy_coeff=0.0, critic_coeff=0.5, loss_critic_type="l2")
    ref.make_value_estimator(ValueEstimators.GAE, gamma=GAMMA, lmbda=LMBDA)
    data = make_batch(actor)
    loss.value_estimator(data)
    ref_data = ref.value_estimator(data.clone())
    torch.testing.assert_close(data["advantage"], ref_data["advantage"], rtol=1e-5, atol=1e-5)
    out = loss(data.reshape(-1))
    torch.testing.assert_close(out["loss_objective"], ref(ref_data.reshape(-1))["loss_objective"])
    assert float(out["ess"]) == 1.0
    # at the collecting adversary the gradient is the on-policy score function + beta grad KL
    flat = data.reshape(-1)
    td = adversary(flat.select(*adversary.in_keys).clone())
    valid = (~flat["next", "done"]).float()  # done steps carry no noise: no score, no KL
    expected = (
        (flat["transition_advantage"] * td["transition_log_prob"] + 0.2 * td["transition_kl"]) * valid
    ).mean()
    params = list(adversary.parameters())
    for g, g_ref in zip(grads(out["loss_adversary"], params), grads(expected, params), strict=True):
        torch.testing.assert_close(g, g_ref)
    # without the collecting adversary's log-probs it refuses
    with pytest.raises(KeyError, match="transition_log_prob"):
        loss.loss_adversary(flat.exclude("transition_log_prob"))


def _adversary_outputs(adversary, data):
    with torch.no_grad():
        out = adversary(data.select(*adversary.in_keys).clone())
    # done steps carry no noise (docs/CONTRACTS.md): their ratio is 1
    return out["log_transition_ratio"].exp().masked_fill(data["next", "done"], 1.0)


def test_tg_ac_against_loop_reference():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    beta, coeff = 0.3, 0.5
    loss = TGACLoss(actor, critic, adversary, beta=beta, critic_coeff=coeff, entropy_bonus=False)
    loss.make_value_estimator(gamma=GAMMA)
    data = make_batch(actor, B=2, T=5)
    perturb_(actor)
    out = loss(data.clone())
    rho = _adversary_outputs(adversary, data)
    B, T = data.shape
    obj = crit = 0.0
    with torch.no_grad():
        lp_new = actor.get_dist(data.clone()).log_prob(data["action"])
    adv_td = adversary(data.select(*adversary.in_keys).clone())
    adv_terms = []
    for b in range(B):
        for t in range(T):
            with torch.no_grad():
                v = critic.module(data["observation"][b, t])
                nv = critic.module(data["next", "observation"][b, t])
            nterm = 0.0 if data["next", "terminated"][b, t] else 1.0
            delta = data["next", "reward"][b, t] + GAMMA * nterm * nv - v  # Algorithm 2, line 6
            A = rho[b, t] * delta  # lambda = 0: one-step ratio-weighted TD
            obj = obj - A * (lp_new[b, t] - data["action_log_prob"][b, t]).exp()
            crit = crit + coeff * (A + v - critic.module(data["observation"][b, t])) ** 2
            # adversary: sg(rho delta) grad log p~ (value rho_theta delta) + beta KL
            lr = adv_td["log_transition_ratio"][b, t]
            valid = 0.0 if data["next", "done"][b, t] else 1.0
            adv_terms.append(valid * (delta * lr.exp() + beta * adv_td["transition_kl"][b, t]))
    torch.testing.assert_close(
        out["loss_objective"], (obj / (B * T)).squeeze(), rtol=1e-5, atol=1e-6
    )
    torch.testing.assert_close(out["loss_critic"], (crit / (B * T)).squeeze(), rtol=1e-5, atol=1e-6)
    ref_adv = torch.stack(adv_terms).mean()
    torch.testing.assert_close(out["loss_adversary"], ref_adv, rtol=1e-5, atol=1e-6)
    params = list(adversary.parameters())
    for g, g_ref in zip(grads(out["loss_adversary"], params), grads(ref_adv, params), strict=True):
        torch.testing.assert_close(g, g_ref, rtol=1e-5, atol=1e-6)
    assert float(out["clip_fraction"]) == 0.0


@pytest.mark.parametrize("with_critic", [False, True])
def test_tg_pg_against_loop_reference(with_critic):
    actor, adversary = make_actor(), make_adversary()
    critic = make_critic() if with_critic else None
    beta = 0.1
    loss = TGPGLoss(actor, critic, adversary, beta=beta, entropy_bonus=False)
    loss.make_value_estimator(gamma=GAMMA)
    data = make_batch(actor, B=2, T=6)
    out = loss(data.clone())
    rho = _adversary_outputs(adversary, data)
    B, T = data.shape
    done = data["next", "done"][..., 0]
    r = data["next", "reward"][..., 0]
    with torch.no_grad():
        V = critic.module(data["observation"])[..., 0] if with_critic else torch.zeros(B, T)
    G = torch.zeros(B, T)
    for b in range(B):
        for t in range(T):  # Eq. 3.11: G_t = sum_{t'>=t} gamma^{t'-t} prod_{i=t}^{t'} rho_i r_t'
            W, g = 1.0, 0.0
            for tp in range(t, T):
                W = W * rho[b, tp, 0]
                g = g + GAMMA ** (tp - t) * W * r[b, tp]
                if done[b, tp]:
                    break
            G[b, t] = g
    G_next = torch.cat([G[:, 1:], torch.zeros(B, 1)], 1) * (~done)
    psi = r + GAMMA * G_next - V
    lp_new = actor.get_dist(data.clone()).log_prob(data["action"])
    ratio_pi = (lp_new - data["action_log_prob"]).exp()
    torch.testing.assert_close(
        out["loss_objective"], (-(G - V) * ratio_pi).mean(), rtol=1e-5, atol=1e-6
    )
    if with_critic:
        v_pred = critic.module(data["observation"])[..., 0]
        torch.testing.assert_close(
            out["loss_critic"], 0.5 * ((G - v_pred) ** 2).mean(), rtol=1e-5, atol=1e-6
        )
    else:
        assert "loss_critic" not in out.keys()
    adv_td = adversary(data.select(*adversary.in_keys).clone())
    ref_adv = (
        (psi * adv_td["log_transition_ratio"][..., 0].exp() + beta * adv_td["transition_kl"][..., 0])
        * (~done)
    ).mean()
    torch.testing.assert_close(out["loss_adversary"], ref_adv, rtol=1e-5, atol=1e-6)
    params = list(adversary.parameters())
    for g, g_ref in zip(grads(out["loss_adversary"], params), grads(ref_adv, params), strict=True):
        torch.testing.assert_close(g, g_ref, rtol=1e-5, atol=1e-6)
    # the actor's gradient is REINFORCE's sum of -(G - V) grad log pi at the collecting policy
    aparams = list(actor.parameters())
    ref_obj = (-(G - V) * lp_new).mean()
    for g, g_ref in zip(
        grads(out["loss_objective"], aparams), grads(ref_obj, aparams), strict=True
    ):
        torch.testing.assert_close(g, g_ref, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------------------------
# the key test: E[transition-gradient estimate] = exact gradient on a tabular problem

S, A_T, K_T, TERMINAL = 3, 2, 3, 3
GAMMA_T, LMBDA_T, BETA_T = 0.8, 0.9, 0.5


class TabularAdversary(torch.nn.Module):
    def __init__(self, theta, log_p):
        super().__init__()
        self.theta = torch.nn.Parameter(theta.clone())
        self.register_buffer("log_p", log_p)

    def forward(self, s, a, k):
        logq = self.theta.log_softmax(-1)[s, a]  # [..., K]
        logp = self.log_p[s, a]
        lp = logq.gather(-1, k.unsqueeze(-1))
        kl = (logq.exp() * (logq - logp)).sum(-1, keepdim=True)
        return lp, lp - logp.gather(-1, k.unsqueeze(-1)), kl


def _tabular_problem():
    g = torch.Generator().manual_seed(1)
    next_state = torch.randint(0, S, (S, A_T, K_T), generator=g)
    next_state[:, :, 2] = TERMINAL  # outcome 2 ends the episode
    log_p = (torch.randn(S, A_T, K_T, generator=g, dtype=torch.float64) * 0.5).log_softmax(-1)
    theta = log_p + 0.5 * torch.randn(S, A_T, K_T, generator=g, dtype=torch.float64)
    R = torch.randn(S, A_T, K_T, generator=g, dtype=torch.float64)
    pi = torch.randn(S, A_T, generator=g, dtype=torch.float64).softmax(-1)
    mu0 = torch.full((S,), 1.0 / S, dtype=torch.float64)
    return next_state, log_p, theta, R, pi, mu0


def _exact(theta, next_state, log_p, R, pi, mu0):
    """V~ by a linear solve; J = mu0.V~ + beta sum_{s,a} sg(d_gamma(s,a)) KL(s,a)."""
    q = theta.softmax(-1)
    onehot = torch.nn.functional.one_hot(next_state, S + 1)[..., :S].to(q.dtype)  # [S, A, K, S]
    M = torch.einsum("sa,sak,sakt->st", pi, q, onehot)
    r = torch.einsum("sa,sak,sak->s", pi, q, R)
    inv = torch.linalg.inv(torch.eye(S, dtype=q.dtype) - GAMMA_T * M)
    V = inv @ r
    d = (mu0 @ inv).detach()  # discounted visitation sum_t gamma^t P(s_t = s), held fixed
    kl = (q * (q.log() - log_p)).sum(-1)
    J = mu0 @ V + BETA_T * (d[:, None] * pi * kl).sum()
    return J, V.detach()


def _sample(kernel_log, n, L, next_state, R, pi, mu0, gen):
    """n episodes of at most L steps from the kernel exp(kernel_log); padded after termination."""
    s = torch.multinomial(mu0, n, replacement=True, generator=gen)
    alive = torch.ones(n, dtype=torch.bool)
    cols = {key: [] for key in ("s", "a", "k", "ns", "alive", "term")}
    for _ in range(L):
        a = torch.multinomial(pi[s], 1, generator=gen).squeeze(-1)
        k = torch.multinomial(kernel_log[s, a].exp(), 1, generator=gen).squeeze(-1)
        ns = next_state[s, a, k]
        term = alive & (ns == TERMINAL)
        for key, val in zip(cols, (s, a, k, ns, alive.clone(), term), strict=True):
            cols[key].append(val)
        alive = alive & ~term
        s = torch.where(alive, ns, torch.zeros_like(ns))
    return {key: torch.stack(val, 1) for key, val in cols.items()}  # [n, L]


def _estimator_batch(ep, V, R, adversary, log_p, mode):
    n, L = ep["s"].shape
    alive = ep["alive"].unsqueeze(-1)
    term = ep["term"].unsqueeze(-1)
    done = term | ~alive
    done[:, -1] = True  # truncated at L (negligible mass: the test bounds it)
    v = torch.where(alive, V[ep["s"]].unsqueeze(-1), 0.0)
    nv = torch.where(alive & ~term, V[ep["ns"].clamp_max(S - 1)].unsqueeze(-1), 0.0)
    r = torch.where(alive, R[ep["s"], ep["a"], ep["k"]].unsqueeze(-1), 0.0)
    with torch.no_grad():
        lq = adversary.theta.log_softmax(-1)[ep["s"], ep["a"], ep["k"]].unsqueeze(-1)
    log_ratio = torch.where(alive, lq - log_p[ep["s"], ep["a"], ep["k"]].unsqueeze(-1), 0.0)
    if mode == "adversarial":
        log_ratio = torch.zeros_like(log_ratio)  # data from p~: the estimate needs no ratios
    terms = ratio_weighted_gae_terms(
        GAMMA_T,
        LMBDA_T,
        v,
        nv,
        r,
        done,
        term,
        log_ratio,
        state_correction=True,
        state_ratio_clip=None,
    )
    discount = GAMMA_T ** torch.arange(L, dtype=torch.float64).view(1, L, 1)
    return TensorDict(
        {
            "s": ep["s"],
            "a": ep["a"],
            "next": {"k": ep["k"]},
            "transition_advantage": terms.transition_advantage,
            # the loss weighs each sample by the state weight; Theorem 3's exact gradient also
            # weighs step t by gamma^t (the thesis's "proportional to" drops it), and padded steps by 0
            "state_weight": terms.state_weight * discount * alive,
            "transition_log_prob": lq,
        },
        [n, L],
    )


@pytest.mark.parametrize("mode", ["nominal", "adversarial"])
def test_transition_gradient_is_unbiased_on_tabular_problem(mode):
    """Mean of loss_adversary's gradient over sampled episodes = exact gradient of J (see _exact).

    Matched quantity: grad_theta [ E_{s0~mu0}[V_{pi,p~}(s0)] + beta sum_{s,a} sg(d(s,a)) KL(s,a) ]
    with d(s,a) = sum_t gamma^t P_{p~}(s_t=s, a_t=a), i.e. the loss with each sample weighted by
    gamma^t (and, in nominal mode, by the untruncated state weight), summed over an episode, and
    with the exact critic V_{pi,p~} as the baseline/target. Tolerance: 4.5 standard errors per
    component, estimated from 40 independent groups of 2500 episodes (fixed seed).
    """
    next_state, log_p, theta, R, pi, mu0 = _tabular_problem()
    theta_x = theta.clone().requires_grad_(True)
    J, V = _exact(theta_x, next_state, log_p, R, pi, mu0)
    (exact,) = torch.autograd.grad(J, theta_x)

    adversary = TabularAdversary(theta, log_p)
    module = TensorDictModule(
        adversary,
        ["s", "a", ("next", "k")],
        ["transition_log_prob", "log_transition_ratio", "transition_kl"],
    )
    dummy_actor = make_actor()
    loss = TGPPOLoss(dummy_actor, make_critic(), module, beta=BETA_T, collection=mode)

    gen = torch.Generator().manual_seed(2)
    groups, n, L = 40, 2500, 40
    kernel = log_p if mode == "nominal" else theta.log_softmax(-1)
    estimates = []
    control = []  # nominal data without the ratios: must be detectably wrong
    for _ in range(groups):
        ep = _sample(kernel, n, L, next_state, R, pi, mu0, gen)
        assert not ep["alive"][:, -1].any()
        td = _estimator_batch(ep, V, R, adversary, log_p, mode).reshape(-1)
        (g,) = torch.autograd.grad(loss.loss_adversary(td)["loss_adversary"] * L, adversary.theta)
        estimates.append(g)
        if mode == "nominal":
            td_bad = _estimator_batch(ep, V, R, adversary, log_p, "adversarial").reshape(-1)
            td_bad["transition_log_prob"] = log_p[
                td_bad["s"], td_bad["a"], td_bad["next", "k"]
            ].unsqueeze(-1)
            loss.collection = "adversarial"  # treat nominal data as if it came from p~
            (g_bad,) = torch.autograd.grad(
                loss.loss_adversary(td_bad)["loss_adversary"] * L, adversary.theta
            )
            loss.collection = "nominal"
            control.append(g_bad)
    est = torch.stack(estimates)
    mean, se = est.mean(0), est.std(0) / math.sqrt(groups)
    z = (mean - exact).abs() / se
    assert z.max() < 4.5, (z.max(), mean, exact)
    assert (mean - exact).norm() < 0.1 * exact.norm()
    if mode == "nominal":
        ctrl = torch.stack(control)
        z_bad = (ctrl.mean(0) - exact).abs() / (ctrl.std(0) / math.sqrt(groups))
        assert z_bad.max() > 10


# ------------------------------------------------------------------------------------------------
# integration with the real TransitionAdversary


@pytest.mark.skipif(
    importlib.util.find_spec("torchrl_tg.modules.adversary") is None,
    reason="TransitionAdversary not available",
)
def test_done_steps_carry_no_ratio_and_no_adversary_signal():
    actor, critic, adversary = make_actor(), make_critic(), make_adversary()
    loss = TGPPOLoss(actor, critic, adversary, beta=0.5)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    data = make_batch(actor, p_done=0.5)
    loss.value_estimator(data)
    done = data["next", "done"]
    assert done.any() and (~done).any()
    assert (data["transition_advantage"][done] == 0).all()
    # changing the noise of done steps changes nothing (their ratio is 1 whatever the adversary says)
    other = make_batch(actor, p_done=0.5)
    other.update(data.select("observation", "action", "action_log_prob"))
    other["next"] = data["next"].clone()
    other["next", "transition_noise"] = torch.where(
        done, (data["next", "transition_noise"] + 1) % K, data["next", "transition_noise"]
    )
    loss.value_estimator(other)
    torch.testing.assert_close(other["advantage"], data["advantage"])
    flat = data.reshape(-1)[done.reshape(-1)]
    out = loss.loss_adversary(flat)
    g = grads(out["loss_adversary"], list(adversary.parameters()))
    assert all(x is None or (x == 0).all() for x in g)


def test_with_transition_adversary():
    from torchrl_tg.modules import make_transition_adversary

    D, std = 2, 0.05
    actor, critic = make_actor(), make_critic()
    adversary = make_transition_adversary(OBS, ACT, velocity_dim=D, std=std, hidden_sizes=(8,))
    data = make_batch(actor)
    data["next", "transition_noise"] = std * torch.randn(*data.shape, D)
    opts = dict(
        entropy_coeff=0.01, critic_coeff=0.5, loss_critic_type="l2", normalize_advantage=True
    )
    loss = TGPPOLoss(actor, critic, adversary, beta=0.1, **opts)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    ref = ClipPPOLoss(actor, critic, **opts)
    ref.make_value_estimator(ValueEstimators.GAE, gamma=GAMMA, lmbda=LMBDA)
    loss.value_estimator(data)
    out = loss(data.reshape(-1))
    # initialised at the nominal kernel: ratio 1, KL 0, the agent part is ClipPPOLoss
    torch.testing.assert_close(out["ratio_mean"], torch.tensor(1.0), rtol=1e-5, atol=1e-5)
    assert abs(float(out["kl"])) < 1e-5
    out_ref = ref(ref.value_estimator(data.clone()).reshape(-1))
    torch.testing.assert_close(
        out["loss_objective"], out_ref["loss_objective"], rtol=1e-4, atol=1e-5
    )
    # one adversary step on its own optimiser changes the kernel, not the agent
    opt = torch.optim.SGD(loss.adversary_parameters(), lr=1.0)
    before = [p.clone() for p in loss.agent_parameters()]
    out["loss_adversary"].backward()
    opt.step()
    assert all(torch.equal(a, b) for a, b in zip(before, loss.agent_parameters(), strict=True))
    data2 = data.exclude("log_transition_ratio")
    loss.value_estimator(data2)
    assert not torch.allclose(
        data2["log_transition_ratio"], torch.zeros_like(data2["log_transition_ratio"])
    )


# ------------------------------------------------------------------------------------------------
# misuse is loud: unknown keywords, flat minibatches, missing estimator outputs


@pytest.mark.parametrize("cls", [TGPPOLoss, TGACLoss, TGPGLoss])
@pytest.mark.parametrize(
    "kwargs, name, hint",
    [
        (dict(betta=0.1), "betta", "did you mean 'beta'"),
        (dict(entropy_cooef=0.01), "entropy_cooef", "did you mean 'entropy_coeff'"),
        (dict(lmbda=0.9), "lmbda", "make_value_estimator"),
        (dict(state_correction=True), "state_correction", "make_value_estimator"),
    ],
)
def test_unknown_keyword_arguments_raise(cls, kwargs, name, hint):
    with pytest.raises(TypeError, match=f"unexpected keyword argument '{name}'") as info:
        cls(make_actor(), make_critic(), make_adversary(), **kwargs)
    msg = str(info.value)
    assert cls.__name__ in msg and hint in msg
    assert "Accepted keyword arguments:" in msg and "beta" in msg and "clip_value" in msg


def test_forwarded_keywords_still_reach_clip_ppo_loss():
    loss = TGPPOLoss(make_actor(), make_critic(), make_adversary(), clip_value=0.3,
                     separate_losses=True, reduction="sum")
    assert float(loss.clip_value) == pytest.approx(0.3) and loss.reduction == "sum"
    assert loss.separate_losses


def test_estimator_unknown_keyword_raises():
    with pytest.raises(TypeError, match="'lambda_'.*Accepted keyword arguments: .*lmbda"):
        RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=None, lambda_=0.5)
    RatioWeightedGAE(gamma=0.9, lmbda=0.9, value_network=None, time_dim=-1)  # forwarded to GAE


@pytest.mark.parametrize("cls", [TGPPOLoss, TGACLoss, TGPGLoss])
def test_refuses_to_estimate_on_flat_minibatches(cls):
    actor = make_actor()
    loss = cls(actor, make_critic(), make_adversary())
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    data = make_batch(actor)
    flat = data.reshape(-1)[torch.randperm(data.numel())[:16]]
    with pytest.raises(ValueError, match="no time dimension") as info:
        loss(flat)
    msg = str(info.value)
    assert "loss.value_estimator(batch)" in msg  # hand-written loop
    assert "gae=loss.value_estimator" in msg  # TorchRL trainer
    assert "RatioWeightedGAE.for_loss(loss)" in msg  # config system
    with pytest.raises(ValueError, match="no time dimension"):
        loss.loss_adversary(flat)
    # with the time dimension (2 batch dims, or one dim named "time") it runs the estimator
    assert "loss_adversary" in loss(data.clone()).keys()
    one = data[0].clone()
    with pytest.raises(ValueError, match="no time dimension"):
        loss(one)
    one.refine_names("time")
    assert "loss_adversary" in loss(one).keys()
    # and on a flat minibatch of an estimated batch it is fine
    loss.value_estimator(data)
    assert "loss_adversary" in loss(data.reshape(-1)[:16]).keys()


def test_missing_transition_advantage_names_the_trainer_fix():
    actor = make_actor()
    loss = TGPPOLoss(actor, make_critic(), make_adversary())
    data = make_batch(actor)
    ClipPPOLoss(actor, make_critic()).value_estimator(data)  # a plain GAE: no transition_advantage
    with pytest.raises(KeyError, match="gae=loss.value_estimator") as info:
        loss(data.reshape(-1))
    assert "loss.value_estimator(batch)" in str(info.value)


# ------------------------------------------------------------------------------------------------
# beta: a float buffer, read at every call


@pytest.mark.parametrize(
    "beta, dtype", [(1, torch.float32), (0.25, torch.float32), (torch.tensor(0.5, dtype=torch.float64), torch.float64)]
)
def test_beta_is_a_float_buffer(beta, dtype):
    loss = TGPPOLoss(make_actor(), make_critic(), make_adversary(), beta=beta)
    assert "beta" in dict(loss.named_buffers()) and loss.beta.dtype == dtype and loss.beta.ndim == 0
    initial = float(beta)
    loss.beta.mul_(0.5)  # in place, as a dual-ascent controller on log beta would
    assert float(loss.beta) == pytest.approx(initial * 0.5)
    assert float(beta) == initial  # a tensor given is copied, not shared
    for bad in (-1.0, float("nan"), float("inf"), "1", torch.ones(2)):
        with pytest.raises(ValueError, match="beta"):
            TGPPOLoss(make_actor(), make_critic(), make_adversary(), beta=bad)


def test_beta_written_in_place_reaches_the_adversary_loss():
    actor, adversary = make_actor(), make_adversary()
    loss = TGPPOLoss(actor, make_critic(), adversary, beta=0.1)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA)
    data = make_batch(actor)
    loss.value_estimator(data)
    flat = data.reshape(-1)
    before = loss.loss_adversary(flat)["loss_adversary"]
    loss.beta.copy_(torch.tensor(2.1))
    after = loss.loss_adversary(flat)["loss_adversary"]
    td = adversary(flat.select(*adversary.in_keys).clone())
    valid = (~flat["next", "done"]).float()
    # d loss / d beta = mean(w (1 - done) KL), with w = 1 (no state correction)
    torch.testing.assert_close(after - before, 2.0 * (valid * td["transition_kl"]).mean(),
                               rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------------------------------
# keys: the loss, its estimator and the adversary share them


def test_set_keys_reaches_the_transition_adversary_end_to_end():
    from torchrl_tg.modules import make_transition_adversary

    D, std = 2, 0.05
    actor, critic = make_actor(), make_critic()
    adversary = make_transition_adversary(OBS, ACT, velocity_dim=D, std=std, hidden_sizes=(8,))
    perturb_(adversary)
    loss = TGPPOLoss(actor, critic, adversary, beta=0.1)
    loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA, state_correction=True)
    data = make_batch(actor)
    data["next", "transition_noise"] = std * torch.randn(*data.shape, D)
    ref_loss = TGPPOLoss(actor, critic, adversary, beta=0.1)
    ref_loss.make_value_estimator(gamma=GAMMA, lmbda=LMBDA, state_correction=True)
    ref_data = data.clone()
    ref_loss.value_estimator(ref_data)
    ref = ref_loss(ref_data.reshape(-1))

    renamed = dict(
        log_transition_ratio="log_rho", transition_log_prob=("adv", "logp"), transition_kl="kl_xi",
        transition_noise=("next", "xi"), state_weight="w", transition_advantage="psi",
        log_cumulative_ratio="log_W", advantage="A",
    )
    loss.set_keys(**renamed)
    keys = adversary.tensor_keys
    assert (keys.log_ratio, keys.log_prob, keys.kl, keys.noise) == (
        "log_rho", ("adv", "logp"), "kl_xi", ("next", "xi"))
    assert ("next", "xi") in loss.in_keys and ("next", "transition_noise") not in loss.in_keys
    est = loss.value_estimator.tensor_keys
    assert (est.log_transition_ratio, est.state_weight, est.advantage) == ("log_rho", "w", "A")
    data.rename_key_(("next", "transition_noise"), ("next", "xi"))
    loss.value_estimator(data)  # runs the adversary: it writes under the new names
    for key in ("log_rho", ("adv", "logp"), "kl_xi", "w", "psi", "log_W", "A"):
        assert data.get(key, None) is not None, key
    for old in ("log_transition_ratio", "transition_log_prob", "state_weight", "advantage"):
        assert old not in data.keys(), old
    out = loss(data.reshape(-1))
    for k in ("loss_objective", "loss_critic", "loss_adversary", "kl", "ratio_mean", "ess"):
        torch.testing.assert_close(out[k], ref[k], msg=k)


def test_loss_adopts_the_adversary_keys():
    from torchrl_tg.modules import make_transition_adversary

    adversary = make_transition_adversary(OBS, ACT, velocity_dim=1, std=0.1)
    adversary.set_keys(log_ratio="lr", kl="k", log_prob="lp", noise="xi")
    loss = TGPPOLoss(make_actor(), make_critic(), adversary)
    tk = loss.tensor_keys
    assert (tk.log_transition_ratio, tk.transition_kl, tk.transition_log_prob, tk.transition_noise) == (
        "lr", "k", "lp", "xi")
    assert loss.value_estimator.tensor_keys.log_transition_ratio == "lr"


def test_generic_adversary_keys_are_checked():
    with pytest.raises(KeyError, match="transition_kl='kl_other'"):
        loss = TGPPOLoss(make_actor(), make_critic(), make_adversary())
        loss.set_keys(transition_kl="kl_other")
    adversary = TensorDictModule(
        LinearAdversary(), ["observation", "action", ("next", "transition_noise")],
        ["transition_log_prob", "log_transition_ratio", "kl"],
    )
    with pytest.raises(KeyError, match="out_keys"):
        TGPPOLoss(make_actor(), make_critic(), adversary)


def test_adversary_clip_surrogate_against_hand_computed_values_and_gradients():
    """transition_gradient_surrogate(clip_epsilon): max(g r, g clip(r)), g = w psi p~_old / q."""
    from torchrl_tg.objectives.functional import transition_gradient_surrogate as tgs

    psi = torch.tensor([1.0, -1.0, 1.0, -1.0, 2.0])
    behaviour = torch.log(torch.tensor([0.5, 0.5, 0.5, 0.5, 0.5]))
    anchor = torch.log(torch.tensor([0.25, 0.25, 0.25, 0.25, 0.5]))  # p~_old
    # r = p~ / p~_old: 1.5, 1.5, 0.5, 0.5 and 1 (the last at the anchor)
    log_prob = (anchor + torch.log(torch.tensor([1.5, 1.5, 0.5, 0.5, 1.0]))).requires_grad_(True)
    loss = tgs(log_prob, behaviour, psi, clip_epsilon=0.2, anchor_log_prob=anchor)
    g = psi * 0.5 * torch.tensor([1.0, 1.0, 1.0, 1.0, 2.0])  # w psi p~_old / q
    # psi > 0 (the adversary wants r down): r = 1.5 is pessimistic (kept), r = 0.5 clipped to 0.8;
    # psi < 0 (wants r up): r = 1.5 clipped to 1.2, r = 0.5 kept
    expected = g * torch.tensor([1.5, 1.2, 0.8, 0.5, 1.0])
    torch.testing.assert_close(loss.detach(), expected)
    (grad,) = torch.autograd.grad(loss.sum(), log_prob)
    # d/dlogp of g r = g r where unclipped; 0 where the clip binds; at r = 1 the transition gradient
    torch.testing.assert_close(grad, torch.tensor([g[0] * 1.5, 0.0, 0.0, g[3] * 0.5, g[4] * 1.0]))
    unclipped = tgs(log_prob, behaviour, psi)
    (grad_unclipped,) = torch.autograd.grad(unclipped[4], log_prob)
    torch.testing.assert_close(grad[4], grad_unclipped[4])
    with pytest.raises(ValueError, match="anchor_log_prob"):
        tgs(log_prob, behaviour, psi, clip_epsilon=0.2)
