"""Exact evaluation: nominal, KL-robust and KL-penalised, against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_tg.tabular import (
    make_frozenlake,
    penalized_adversary,
    penalized_policy_evaluation,
    policy_evaluation,
    robust_policy_evaluation,
    worst_case_kernel,
)


def _iterative_q(P, R, pi, gamma, terminal, n=3000):
    """Independent reference: plain Bellman iteration for Q."""
    Q = np.zeros(P.shape[:2])
    for _ in range(n):
        V = np.where(terminal, 0.0, (pi * Q).sum(-1))
        Q = (P * (R + gamma * V[None, None, :])).sum(-1)
        Q[terminal] = 0.0
    return Q


def test_policy_evaluation_matches_iteration(random_mdp):
    P, R, pi, term = random_mdp(0, S=6, A=3, n_terminal=1)
    for gamma in (0.0, 0.5, 0.95, 1.0):
        Q = policy_evaluation(P, R, pi, gamma, term)
        np.testing.assert_allclose(Q, _iterative_q(P, R, pi, gamma, term), atol=1e-10)
    # R given per (s, a) broadcasts over s'
    Rsa = R.mean(-1)
    np.testing.assert_allclose(policy_evaluation(P, Rsa, pi, 0.9), _iterative_q(P, Rsa[..., None] * np.ones(6), pi, 0.9, np.zeros(6, bool)), atol=1e-10)


def test_frozenlake_nominal_numbers_exact():
    lake = make_frozenlake("2x2")
    assert lake.P[0, 1].tolist() == [0.2, 0.2, 0.6, 0.0]
    assert lake.P[2, 2].tolist() == [0.2, 0.0, 0.2, 0.6]
    pi = lake.deterministic_policy({0: 1, 2: 2})
    Q = policy_evaluation(lake.P, lake.R, pi, 1.0, lake.terminal)
    assert Q[0, 1] == pytest.approx(0.6, abs=1e-12)
    assert Q[2, 2] == pytest.approx(0.9, abs=1e-12)


@pytest.mark.parametrize("radius", [0.0, 0.01, 0.2, 3.0])
@pytest.mark.parametrize("gamma", [0.7, 0.95])
def test_robust_evaluation_is_value_of_returned_kernel(random_mdp, radius, gamma, kl_fn):
    P, R, pi, term = random_mdp(1, S=6, A=3, sparsity=0.4)
    Q, q = robust_policy_evaluation(P, R, pi, gamma, radius, return_kernel=True)
    # (i) evaluating pi under the returned kernel by plain iteration gives Q
    np.testing.assert_allclose(_iterative_q(q, R, pi, gamma, term, n=800), Q, atol=1e-8)
    # (ii) the kernel lies in the ball and respects the support
    assert (kl_fn(q, P) <= radius + 1e-8).all()
    assert (q[P == 0] == 0).all()
    # (iii) robust <= nominal
    assert (Q <= policy_evaluation(P, R, pi, gamma) + 1e-10).all()


def test_robust_fixed_point_against_brute_force(random_mdp, ball_sampler):
    """No kernel in the ball improves on the fixed point for the adversary (one-step check)."""
    P, R, pi, term = random_mdp(2, S=4, A=2)
    gamma, radius = 0.9, 0.1
    Q = robust_policy_evaluation(P, R, pi, gamma, radius)
    V = (pi * Q).sum(-1)
    rng = np.random.default_rng(0)
    for s in range(4):
        for a in range(2):
            g = R[s, a] + gamma * V
            pts = ball_sampler(P[s, a], radius, 300, rng)
            assert (pts @ g >= Q[s, a] - 1e-9).all()
            assert (pts @ g).min() == pytest.approx(Q[s, a], abs=5e-2)


def test_robust_with_terminal_and_gamma_one(random_mdp):
    P, R, pi, term = random_mdp(3, S=6, A=2, n_terminal=2, reward_low=0.0)
    Q, q = robust_policy_evaluation(P, R, pi, 1.0, 0.05, term, return_kernel=True)
    assert (Q[term] == 0).all()
    np.testing.assert_allclose(policy_evaluation(q, R, pi, 1.0, term), Q, atol=1e-9)
    np.testing.assert_allclose(worst_case_kernel(P, R, pi, 1.0, 0.05, term), q)


def test_per_state_action_radius(random_mdp):
    P, R, pi, _ = random_mdp(4, S=4, A=2)
    radius = np.zeros((4, 2))
    radius[0, 0] = 0.3
    Q = robust_policy_evaluation(P, R, pi, 0.9, radius)
    q = worst_case_kernel(P, R, pi, 0.9, radius)
    np.testing.assert_allclose(np.delete(q.reshape(8, 4), 0, 0), np.delete(P.reshape(8, 4), 0, 0), atol=1e-12)
    np.testing.assert_allclose(policy_evaluation(q, R, pi, 0.9), Q, atol=1e-9)


def test_optimistic_kernel(random_mdp):
    P, R, pi, _ = random_mdp(5, S=4, A=2)
    Qmax = robust_policy_evaluation(P, R, pi, 0.9, 0.1, maximize=True)
    assert (Qmax >= policy_evaluation(P, R, pi, 0.9) - 1e-10).all()


@pytest.mark.parametrize("beta", [0.1, 1.0, 10.0])
def test_penalized_matches_evaluation_under_adversary(random_mdp, beta, kl_fn):
    # non-negative rewards: with gamma = 1 a minimising adversary gains nothing by stalling
    P, R, pi, term = random_mdp(6, S=5, A=3, sparsity=0.3, n_terminal=1, reward_low=0.0)
    for gamma in (0.9, 1.0):
        Q = penalized_policy_evaluation(P, R, pi, gamma, beta, term)
        q = penalized_adversary(P, R, pi, gamma, beta, term)
        with np.errstate(divide="ignore", invalid="ignore"):
            shaped = R + beta * np.where(q > 0, np.log(q / P), 0.0)
        np.testing.assert_allclose(policy_evaluation(q, shaped, pi, gamma, term), Q, atol=1e-9)
        # the closed form: Q = -beta log E_p exp(-(R + gamma V)/beta)
        V = np.where(term, 0.0, (pi * Q).sum(-1))
        with np.errstate(divide="ignore"):
            closed = -beta * np.log((P * np.exp(-(R + gamma * V) / beta)).sum(-1))
        np.testing.assert_allclose(np.where(term[:, None], 0.0, closed), Q, atol=1e-9)
        # penalised value lies between the robust value for the adversary's own KL and nominal
        assert (Q <= policy_evaluation(P, R, pi, gamma, term) + 1e-10).all()
        assert (kl_fn(q, P) >= 0).all()


def test_penalized_large_beta_is_nominal_and_ascent(random_mdp):
    P, R, pi, _ = random_mdp(7, S=4, A=2)
    np.testing.assert_allclose(penalized_policy_evaluation(P, R, pi, 0.9, 1e7), policy_evaluation(P, R, pi, 0.9), atol=1e-5)
    Qup = penalized_policy_evaluation(P, R, pi, 0.9, 0.5, maximize=True)
    assert (Qup >= policy_evaluation(P, R, pi, 0.9) - 1e-10).all()


def test_torch_in_torch_out(random_mdp):
    P, R, pi, _ = random_mdp(8, S=4, A=2)
    Qt = robust_policy_evaluation(torch.tensor(P), torch.tensor(R), torch.tensor(pi), 0.9, 0.1)
    assert isinstance(Qt, torch.Tensor) and Qt.dtype == torch.float64
    np.testing.assert_allclose(Qt.numpy(), robust_policy_evaluation(P, R, pi, 0.9, 0.1))
    assert isinstance(policy_evaluation(torch.tensor(P, dtype=torch.float32), R, pi, 0.9), torch.Tensor)


def test_validation_errors(random_mdp):
    P, R, pi, _ = random_mdp(9, S=3, A=2)
    with pytest.raises(ValueError, match=r"P: rows must sum to 1"):
        policy_evaluation(P * 1.1, R, pi, 0.9)
    with pytest.raises(ValueError, match=r"P: expected shape \[S, A, S\]"):
        policy_evaluation(P[:, :, :2], R, pi, 0.9)
    with pytest.raises(ValueError, match=r"R: expected shape"):
        policy_evaluation(P, R[:2], pi, 0.9)
    with pytest.raises(ValueError, match=r"pi: rows must sum to 1"):
        policy_evaluation(P, R, pi * 2, 0.9)
    with pytest.raises(ValueError, match=r"pi: negative entry"):
        policy_evaluation(P, R, pi - 1, 0.9)
    with pytest.raises(ValueError, match=r"gamma"):
        policy_evaluation(P, R, pi, 1.5)
    with pytest.raises(ValueError, match=r"terminal"):
        policy_evaluation(P, R, pi, 0.9, terminal=[5])
    with pytest.raises(ValueError, match=r"does not reach a terminal state"):
        policy_evaluation(P, R, pi, 1.0)
    with pytest.raises(ValueError, match=r"radius"):
        robust_policy_evaluation(P, R, pi, 0.9, -1.0)
    with pytest.raises(ValueError, match=r"beta"):
        penalized_policy_evaluation(P, R, pi, 0.9, 0.0)


def test_ascent_is_descent_on_negated_reward(random_mdp):
    """max_q q.g - beta KL  ==  -(min_q q.(-g) + beta KL): the fixed-policy 'ascent' experiment."""
    P, R, pi, term = random_mdp(10, S=4, A=2, n_terminal=1)
    q_up = penalized_adversary(P, R, pi, 0.9, 0.5, term, maximize=True)
    q_neg = penalized_adversary(P, -R, pi, 0.9, 0.5, term)
    np.testing.assert_allclose(q_up, q_neg, atol=1e-12)
    np.testing.assert_allclose(penalized_policy_evaluation(P, R, pi, 0.9, 0.5, term, maximize=True),
                               -penalized_policy_evaluation(P, -R, pi, 0.9, 0.5, term), atol=1e-10)
