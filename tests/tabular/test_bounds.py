"""Theorem 5: the corrected performance-gap bound holds; the printed one fails on a counterexample."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_tg.tabular import (
    max_tv_in_kl_ball,
    performance_gap_bound,
    policy_evaluation,
    robust_policy_evaluation,
    thesis_performance_gap_bound,
)


def _gap(P, R, pi, gamma, radius, terminal=None):
    V = (pi * policy_evaluation(P, R, pi, gamma, terminal)).sum(-1)
    Vr = (pi * robust_policy_evaluation(P, R, pi, gamma, radius, terminal)).sum(-1)
    return np.abs(V - Vr).max()


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("radius", [1e-4, 0.01, 0.3])
def test_corrected_bound_holds_on_random_mdps(random_mdp, seed, radius):
    P, R, pi, _ = random_mdp(seed, S=5, A=3, sparsity=0.3, reward_low=-1.0 - seed, reward_high=1.0 - seed)
    for gamma in (0.5, 0.9):
        gap = _gap(P, R, pi, gamma, radius)
        bound = float(performance_gap_bound(P, R, pi, gamma, radius))
        assert gap <= bound + 1e-12
        assert bound <= float(performance_gap_bound(P, R, pi, gamma, radius, method="pinsker")) + 1e-12


def test_thesis_bound_counterexamples():
    # one live state: from 0, stay or move to 1 with probability 1/2; reward -1 for moving; 1 -> 0
    P = np.array([[[0.5, 0.5]], [[1.0, 0.0]]])
    pi = np.ones((2, 1))
    R_neg = np.array([[[0.0, -1.0]], [[0.0, 0.0]]])
    gap = _gap(P, R_neg, pi, 0.9, 0.01)
    assert gap > 0.3  # 0.3217
    assert float(thesis_performance_gap_bound(P, R_neg, pi, 0.9, 0.01)) == 0.0  # max R = 0
    assert gap <= float(performance_gap_bound(P, R_neg, pi, 0.9, 0.01))
    # with positive rewards the printed KL form (A.26) sqrt(2) R / (1-g)^2 * radius fails for small radii
    R_pos = -R_neg
    gap = _gap(P, R_pos, pi, 0.9, 1e-4)
    assert gap > 0.03  # 0.0338
    assert float(thesis_performance_gap_bound(P, R_pos, pi, 0.9, 1e-4, form="kl")) < 0.0142
    assert gap <= float(performance_gap_bound(P, R_pos, pi, 0.9, 1e-4))


def test_max_tv_exact_against_sampled_ball(ball_sampler):
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = rng.dirichlet(np.ones(5) * 0.7)
        for radius in (0.01, 0.2, 2.0):
            tv = float(max_tv_in_kl_ball(p, radius))
            pts = ball_sampler(p, radius, 2000, rng)
            sampled = 0.5 * np.abs(pts - p).sum(-1).max()
            assert sampled <= tv + 1e-9
            assert sampled >= 0.7 * tv  # random tilts come close to the maximiser
            assert tv <= min(1.0, np.sqrt(radius / 2)) + 1e-12


def test_max_tv_closed_forms():
    # two-point p = (a, 1 - a): the maximiser moves mass onto one point until kl = radius
    assert float(max_tv_in_kl_ball(np.array([1.0, 0.0, 0.0]), 1.0)) == 0.0
    assert float(max_tv_in_kl_ball(np.array([0.3, 0.7]), 10.0)) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="gamma < 1"):
        performance_gap_bound(np.ones((1, 1, 1)), np.zeros((1, 1, 1)), np.ones((1, 1)), 1.0, 0.1)
    with pytest.raises(ValueError, match="method"):
        max_tv_in_kl_ball(np.array([0.5, 0.5]), 0.1, method="nope")
