"""Shared fixtures for the tabular toolkit tests: seeded random MDPs and KL-ball samplers."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _restore_rng():
    """Keeps global RNG state unchanged across tests (tests use their own generators)."""
    torch_state = torch.random.get_rng_state()
    np_state = np.random.get_state()
    yield
    torch.random.set_rng_state(torch_state)
    np.random.set_state(np_state)


def _random_mdp(rng: np.random.Generator, S: int, A: int, *, sparsity: float = 0.0, n_terminal: int = 0,
                reward_low: float = -1.0, reward_high: float = 1.0):
    P = rng.gamma(0.5, size=(S, A, S))
    if sparsity:
        P = P * (rng.random((S, A, S)) > sparsity)
        P[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, S, size=(S, A))] += 0.1
    P /= P.sum(-1, keepdims=True)
    R = rng.uniform(reward_low, reward_high, size=(S, A, S))
    terminal = np.zeros(S, dtype=bool)
    terminal[S - n_terminal:] = True
    if n_terminal:
        # every live row reaches a terminal state with probability >= 0.2
        P[~terminal] *= 0.8
        P[~terminal, :, S - n_terminal:] += 0.2 / n_terminal
        P[terminal] = 0.0
        P[terminal, :, :] = np.eye(S)[terminal][:, None, :]
    pi = rng.dirichlet(np.ones(A), size=S)
    return P, R, pi, terminal


@pytest.fixture
def random_mdp():
    """Factory ``random_mdp(seed, S, A, **kw) -> (P, R, pi, terminal)`` (numpy)."""

    def make(seed: int = 0, S: int = 5, A: int = 3, **kw):
        return _random_mdp(np.random.default_rng(seed), S, A, **kw)

    return make


def kl(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(q > 0, q * np.log(q / p), 0.0)
    return terms.sum(-1)


def ball_points(p: np.ndarray, radius: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` random distributions ``q << p`` with ``KL(q || p) <= radius`` (half on the boundary).

    Random tilts ``p exp(c z)`` (some entries dropped), with ``c`` found by bisection so that the
    point lies on the ball's boundary, then half of them pulled inside.
    """
    S = p.shape[-1]
    z = rng.normal(size=(n, S)) * rng.uniform(0.1, 5.0, size=(n, 1))
    drop = (rng.random((n, S)) < 0.2) & (rng.random((n, 1)) < 0.3)
    logp = np.where(p > 0, np.log(np.where(p > 0, p, 1.0)), -np.inf)
    live = (p > 0)[None, :] & ~drop
    live[~live.any(-1)] = p > 0
    base = np.where(live, logp[None, :], -np.inf)

    def q_of(c):
        a = base + c[:, None] * np.where(live, z, 0.0)
        a = a - a.max(-1, keepdims=True)
        w = np.exp(a)
        return w / w.sum(-1, keepdims=True)

    ok = kl(q_of(np.zeros(n)), p) <= radius
    lo, hi = np.zeros(n), np.ones(n)
    inside = kl(q_of(hi), p) <= radius
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        good = kl(q_of(mid), p) <= radius
        lo, hi = np.where(good, mid, lo), np.where(good, hi, mid)
    c = np.where(inside, 1.0, lo)
    c = np.where(np.arange(n) % 2 == 0, c, c * rng.random(n))
    return q_of(c)[ok]


@pytest.fixture
def ball_sampler():
    return ball_points


@pytest.fixture
def kl_fn():
    return kl
