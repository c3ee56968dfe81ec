"""The transition gradient: exact vs finite differences, sample-based vs exact, and descent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_tg.tabular import (
    discounted_occupancy,
    make_frozenlake,
    nominal_logits,
    penalized_adversary,
    penalized_policy_evaluation,
    policy_evaluation,
    policy_gradient,
    sample_episodes,
    sample_policy_gradient,
    sample_transition_gradient,
    transition_gradient,
    transition_objective,
)


def _finite_difference(f, x, h=1e-6):
    grad = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        if not np.isfinite(x[idx]):
            continue
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        grad[idx] = (float(f(xp)) - float(f(xm))) / (2 * h)
    return grad


def _perturbed_logits(P, seed, scale=0.5):
    rng = np.random.default_rng(seed)
    return np.where(P > 0, np.log(np.where(P > 0, P, 1.0)) + scale * rng.normal(size=P.shape), -np.inf)


@pytest.mark.parametrize("beta", [0.0, 0.7])
@pytest.mark.parametrize(("gamma", "n_terminal", "joint"), [(0.9, 0, False), (1.0, 1, False), (0.8, 1, True)])
def test_exact_gradient_matches_finite_differences(random_mdp, beta, gamma, n_terminal, joint):
    P, R, pi, term = random_mdp(10, S=4, A=2, sparsity=0.3, n_terminal=n_terminal)
    logits = _perturbed_logits(P, 0)
    rng = np.random.default_rng(1)
    mu = rng.dirichlet(np.ones(8)).reshape(4, 2) if joint else rng.dirichlet(np.ones(4))
    kw = dict(beta=beta, terminal=term, nominal=P)

    def f(lg):
        return transition_objective(lg, R, pi, gamma, mu, **kw)

    grad = transition_gradient(logits, R, pi, gamma, mu, **kw)
    np.testing.assert_allclose(grad, _finite_difference(f, logits), atol=1e-7)
    assert (grad[P == 0] == 0).all()


def test_occupancy_against_rollout_sum(random_mdp):
    P, R, pi, term = random_mdp(11, S=4, A=2, n_terminal=1)
    mu = np.array([0.5, 0.5, 0.0, 0.0])
    eta = discounted_occupancy(P, pi, 0.9, mu, term)
    ref, dist = np.zeros((4, 2)), mu.copy()
    for t in range(400):
        dist_sa = np.where(term[:, None], 0.0, dist[:, None] * pi)
        ref += 0.9**t * dist_sa
        dist = np.einsum("sa,sat->t", dist_sa, P)
    np.testing.assert_allclose(eta, ref, atol=1e-10)


def _check_estimator(mean, per_episode, exact, n_sigma=5.0, floor=1e-4):
    """|mean - exact| within n_sigma standard errors of the mean, entrywise.

    ``floor`` (1e-3 of the gradients' scale) covers entries whose next state is so rare that the
    sample standard deviation itself is unreliable.
    """
    n = per_episode.shape[0]
    stderr = per_episode.std(0) / np.sqrt(n)
    err = np.abs(mean - exact)
    assert (err <= n_sigma * stderr + floor).all(), f"max z = {np.max(err / (stderr + floor)):.2f}"
    return stderr


@pytest.mark.parametrize("beta", [0.0, 0.5])
def test_sample_transition_gradient_is_unbiased(random_mdp, beta):
    # terminating MDP: every step ends with probability >= 0.2, so 60 steps truncate < 1e-5 mass
    P, R, pi, term = random_mdp(12, S=4, A=2, n_terminal=1)
    logits = _perturbed_logits(P, 3, scale=0.2)
    mu = np.array([1.0, 0.0, 0.0, 0.0])
    gamma = 0.95
    ep = sample_episodes(P, R, pi, mu, num_episodes=20000, max_steps=60, terminal=term,
                         generator=torch.Generator().manual_seed(0))
    mean, per = sample_transition_gradient(logits, P, ep, gamma, beta, return_per_episode=True)
    exact = transition_gradient(logits, R, pi, gamma, mu, beta=beta, terminal=term, nominal=P)
    stderr = _check_estimator(mean, per, exact)
    assert stderr.max() < 0.05  # the test has power: standard errors are small
    assert np.abs(exact).max() > 0.05


def test_sample_transition_gradient_joint_start_and_torch(random_mdp):
    P, R, pi, term = random_mdp(13, S=3, A=2, n_terminal=1)
    mu = np.zeros((3, 2))
    mu[0, 1] = 1.0
    logits = nominal_logits(P)
    ep = sample_episodes(torch.tensor(P), torch.tensor(R), torch.tensor(pi), mu, num_episodes=20000,
                         max_steps=60, terminal=term, generator=torch.Generator().manual_seed(1))
    assert isinstance(ep["states"], torch.Tensor) and ep["joint_start"]
    assert (ep["actions"][:, 0] == 1).all()
    mean, per = sample_transition_gradient(torch.tensor(logits), torch.tensor(P), ep, 0.9, return_per_episode=True)
    assert isinstance(mean, torch.Tensor)
    exact = transition_gradient(logits, R, pi, 0.9, mu, terminal=term)
    _check_estimator(mean.numpy(), per.numpy(), exact)


def test_sample_policy_gradient_is_unbiased(random_mdp):
    P, R, pi0, term = random_mdp(14, S=4, A=2, n_terminal=1)
    rng = np.random.default_rng(5)
    pol_logits = rng.normal(size=(4, 2))
    pi = np.exp(pol_logits) / np.exp(pol_logits).sum(-1, keepdims=True)
    k_logits = _perturbed_logits(P, 6, scale=0.2)
    mu = np.array([0.5, 0.5, 0.0, 0.0])
    ep = sample_episodes(P, R, pi, mu, num_episodes=20000, max_steps=60, terminal=term,
                         generator=torch.Generator().manual_seed(2))
    mean, per = sample_policy_gradient(pol_logits, k_logits, P, ep, 0.95, 0.3, return_per_episode=True)
    exact = policy_gradient(pol_logits, k_logits, R, 0.95, mu, 0.3, term, nominal=P)
    _check_estimator(mean, per, exact)

    def f(x):
        pi_x = np.exp(x) / np.exp(x).sum(-1, keepdims=True)
        return transition_objective(k_logits, R, pi_x, 0.95, mu, 0.3, term, nominal=P)

    np.testing.assert_allclose(exact, _finite_difference(f, pol_logits), atol=1e-7)


def test_exact_descent_converges_to_penalized_adversary():
    lake = make_frozenlake("2x2")
    pi = lake.deterministic_policy({0: 1, 2: 2})
    beta = 2.0
    logits = nominal_logits(lake.P)
    for _ in range(300):
        logits = logits - 1.0 * transition_gradient(logits, lake.R, pi, 1.0, lake.initial_distribution,
                                                    beta=beta, terminal=lake.terminal, nominal=lake.P)
    q = np.exp(logits - logits.max(-1, keepdims=True))
    q /= q.sum(-1, keepdims=True)
    q_star = penalized_adversary(lake.P, lake.R, pi, 1.0, beta, lake.terminal)
    for s, a in ((0, 1), (2, 2)):  # the pairs the policy visits
        np.testing.assert_allclose(q[s, a], q_star[s, a], atol=1e-6)
    Q_star = penalized_policy_evaluation(lake.P, lake.R, pi, 1.0, beta, lake.terminal)
    J = transition_objective(logits, lake.R, pi, 1.0, lake.initial_distribution, beta, lake.terminal, nominal=lake.P)
    assert float(J) == pytest.approx(Q_star[0, 1], abs=1e-8)
    # the plain Q under the learned kernel is lower than the nominal 0.6 and 0.9
    Q = policy_evaluation(q, lake.R, pi, 1.0, lake.terminal)
    assert Q[0, 1] < 0.6 and Q[2, 2] < 0.9


def test_gradient_validation():
    lake = make_frozenlake("2x2")
    pi = lake.deterministic_policy({0: 1})
    with pytest.raises(ValueError, match="nominal"):
        transition_gradient(nominal_logits(lake.P), lake.R, pi, 1.0, lake.initial_distribution, beta=1.0,
                            terminal=lake.terminal)
    with pytest.raises(ValueError, match="infinite KL"):
        transition_gradient(np.zeros((4, 4, 4)), lake.R, pi, 1.0, lake.initial_distribution, beta=1.0,
                            terminal=lake.terminal, nominal=lake.P)
    with pytest.raises(ValueError, match="initial_distribution"):
        transition_gradient(nominal_logits(lake.P), lake.R, pi, 1.0, np.ones(4), terminal=lake.terminal)
    with pytest.raises(ValueError, match="logits"):
        transition_gradient(np.zeros((4, 4)), lake.R, pi, 1.0, lake.initial_distribution)
    with pytest.raises(ValueError, match="entirely -inf"):
        transition_gradient(np.full((4, 4, 4), -np.inf), lake.R, pi, 1.0, lake.initial_distribution)


def test_frozenlake_2x2_gradient_points_away_from_the_hole():
    """The module's former doctest: on the 2x2 lake with the policy going right from 0, the exact
    transition gradient (beta = 0, gamma = 1) at (0, right) moves mass towards state 2 and away from
    the hole (state 1), with the values it had."""
    import numpy as np

    from torchrl_tg.tabular import make_frozenlake, nominal_logits, transition_gradient

    lake = make_frozenlake("2x2")
    pi = lake.deterministic_policy({0: 1, 2: 2})
    grad = transition_gradient(nominal_logits(lake.P), lake.R, pi, 1.0, lake.initial_distribution,
                               terminal=lake.terminal)
    assert (np.round(grad[0, 1], 3) + 0.0).tolist() == [0.0, -0.277, 0.277, 0.0]
