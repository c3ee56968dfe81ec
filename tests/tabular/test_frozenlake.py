"""The thesis's FrozenLake: nominal numbers, step limits, and the expected switch points."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_tg.tabular import (
    make_frozenlake,
    policy_evaluation,
    robust_policy_iteration,
    time_augment,
)

LEFT, DOWN, RIGHT, UP = range(4)


def test_maps_and_slip():
    for name, (S, holes) in {"2x2": (4, 1), "4x4": (16, 4), "8x8": (64, 10)}.items():
        lake = make_frozenlake(name)
        assert lake.P.shape == (S, 4, S)
        np.testing.assert_allclose(lake.P.sum(-1), 1.0)
        assert int(lake.terminal.sum()) == holes + 1
        assert lake.initial_distribution[0] == 1.0
    lake = make_frozenlake("4x4")
    # from the start, "right" moves right w.p. 0.6, up (blocked: stay) 0.2, down 0.2
    assert lake.P[0, RIGHT, 1] == pytest.approx(0.6)
    assert lake.P[0, RIGHT, 0] == pytest.approx(0.2)
    assert lake.P[0, RIGHT, 4] == pytest.approx(0.2)
    assert lake.R[1, DOWN, 5] == pytest.approx(-0.3) and lake.R[14, RIGHT, 15] == 1.0
    with pytest.raises(ValueError, match="unknown map"):
        make_frozenlake("3x3")
    with pytest.raises(ValueError, match="slip"):
        make_frozenlake("2x2", slip=(0.5, 0.2, 0.2))


def test_thesis_nominal_values_gamma_one():
    lake = make_frozenlake("2x2")
    Q = policy_evaluation(lake.P, lake.R, lake.deterministic_policy({0: DOWN, 2: RIGHT}), 1.0, lake.terminal)
    assert (Q[0, DOWN], Q[2, RIGHT]) == (pytest.approx(0.6, abs=1e-12), pytest.approx(0.9, abs=1e-12))
    # with gamma = 1 and no step limit, "left" at 0 never meets the hole and is optimal
    pi, Qs = robust_policy_iteration(lake.P, lake.R, 1.0, radius=0.0, terminal=lake.terminal)
    assert pi[0].argmax() == LEFT and Qs[0, LEFT] == pytest.approx(1.0)


def test_time_augmentation_matches_long_horizon_value():
    lake = make_frozenlake("2x2")
    pi = lake.deterministic_policy({0: DOWN, 2: RIGHT})
    long = make_frozenlake("2x2", step_limit=200)
    Q = policy_evaluation(long.P, long.R, long.deterministic_policy({0: DOWN, 2: RIGHT}), 1.0, long.terminal)
    assert Q[long.state_index(0), DOWN] == pytest.approx(0.6, abs=1e-9)
    with pytest.raises(ValueError, match="step_limit"):
        time_augment(lake.P, lake.R, lake.terminal, lake.initial_distribution, 0)
    assert pi.shape == (4, 4)


def _action_at_start(lake, gamma, radius):
    pi, Q = robust_policy_iteration(lake.P, lake.R, gamma, radius=radius, terminal=lake.terminal)
    return int(pi[lake.state_index(0)].argmax()), Q[lake.state_index(0)]


@pytest.mark.parametrize(("gamma", "below", "above"), [(0.8, 0.01, 0.05), (0.7, 0.05, 0.2)])
def test_expected_switch_brackets(gamma, below, above):
    lake = make_frozenlake("2x2")
    assert _action_at_start(lake, gamma, 0.0)[0] == DOWN
    assert _action_at_start(lake, gamma, below)[0] == DOWN
    assert _action_at_start(lake, gamma, above)[0] == LEFT


def test_four_step_limit():
    lake = make_frozenlake("2x2", step_limit=4)
    a, Q = _action_at_start(lake, 1.0, 0.0)
    assert a == DOWN
    assert Q[DOWN] == pytest.approx(0.5088, abs=1e-4) and Q[LEFT] == pytest.approx(0.5064, abs=1e-4)
    # the robust optimum "stays down" for small radii only
    assert _action_at_start(lake, 1.0, 0.1)[0] == DOWN
    assert _action_at_start(lake, 1.0, 0.2)[0] == LEFT
