"""Robust policy iteration against exhaustive search over deterministic policies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from torchrl_tg.tabular import (
    penalized_policy_evaluation,
    robust_policy_evaluation,
    robust_policy_iteration,
)


@pytest.mark.parametrize(("radius", "beta"), [(0.0, None), (0.05, None), (0.5, None), (None, 0.3)])
def test_max_min_policy_beats_every_deterministic_policy(random_mdp, radius, beta):
    P, R, _, _ = random_mdp(20, S=4, A=3, sparsity=0.3)
    gamma = 0.9
    pi, Q = robust_policy_iteration(P, R, gamma, radius=radius, beta=beta)
    assert ((pi == 0) | (pi == 1)).all() and (pi.sum(-1) == 1).all()
    V = (pi * Q).sum(-1)

    def evaluate(p):
        if beta is None:
            return robust_policy_evaluation(P, R, p, gamma, radius)
        return penalized_policy_evaluation(P, R, p, gamma, beta)

    np.testing.assert_allclose(evaluate(pi), Q, atol=1e-9)
    best = np.full(4, -np.inf)
    for actions in itertools.product(range(3), repeat=4):
        p = np.eye(3)[list(actions)]
        Vp = (p * evaluate(p)).sum(-1)
        assert (Vp <= V + 1e-8).all()
        best = np.maximum(best, Vp)
    np.testing.assert_allclose(V, best, atol=1e-8)


def test_requires_exactly_one_of_radius_and_beta(random_mdp):
    P, R, _, _ = random_mdp(21, S=3, A=2)
    with pytest.raises(ValueError, match="exactly one"):
        robust_policy_iteration(P, R, 0.9)
    with pytest.raises(ValueError, match="exactly one"):
        robust_policy_iteration(P, R, 0.9, radius=0.1, beta=1.0)
