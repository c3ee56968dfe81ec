"""Benchmark: one KL-robust Bellman sweep, batched dual solver vs a per-(s, a) scipy loop.

A dense random MDP with S = 500 states and A = 8 actions (4000 inner problems over 500 next
states each). The batched solver (:func:`torchrl_tg.tabular.kl_robust_backup`, safeguarded Newton
on the dual in torch float64) is timed against a Python loop of
``scipy.optimize.minimize_scalar(method="bounded")`` on the same one-dimensional dual, with the
tolerance chosen so both agree to ~1e-9 on the values. Not a test; run:

    OMP_NUM_THREADS=1 python benchmarks/tabular_bellman.py

and it prints the per-sweep times and their ratio (target: >= 50x).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from torchrl_tg.tabular import kl_robust_backup


def scipy_sweep(p: np.ndarray, g: np.ndarray, radius: float, xatol: float) -> np.ndarray:
    """Reference: one bounded scalar maximisation of the dual per (s, a)."""
    out = np.empty(p.shape[0])
    logp = np.log(p)
    for i in range(p.shape[0]):
        gi, lpi = g[i], logp[i]
        gmin = gi.min()
        span = gi.max() - gmin

        def neg_dual(lam, gi=gi, lpi=lpi, gmin=gmin):
            return -(gmin - lam * logsumexp(lpi - (gi - gmin) / lam) - lam * radius)

        res = minimize_scalar(neg_dual, bounds=(1e-12 * span, 1e3 * span), method="bounded",
                              options={"xatol": xatol * span})
        out[i] = -res.fun
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=500)
    parser.add_argument("--actions", type=int, default=8)
    parser.add_argument("--radius", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    S, A, gamma = args.states, args.actions, 0.9
    P = rng.dirichlet(np.ones(S), size=(S, A))
    R = rng.uniform(-1, 1, size=(S, A, S))
    V = rng.uniform(-5, 5, size=S)
    g = (R + gamma * V[None, None, :]).reshape(S * A, S)
    p = P.reshape(S * A, S)
    pt, gt = torch.tensor(p), torch.tensor(g)

    kl_robust_backup(pt, gt, args.radius)  # warm-up
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        v_batched, _ = kl_robust_backup(pt, gt, args.radius)
        times.append(time.perf_counter() - t0)
    t_batched = min(times)

    t0 = time.perf_counter()
    v_scipy = scipy_sweep(p, g, args.radius, xatol=1e-9)
    t_scipy = time.perf_counter() - t0

    diff = np.abs(v_batched.numpy() - v_scipy).max()
    print(f"dense random MDP: S={S}, A={A}, next states per row={S}, radius={args.radius}, torch threads=1")
    print(f"batched dual (torch float64, safeguarded Newton): {t_batched * 1e3:8.1f} ms per sweep (best of {args.repeats})")
    print(f"scipy minimize_scalar loop ({S * A} calls):       {t_scipy * 1e3:8.1f} ms per sweep")
    print(f"max |value difference| = {diff:.2e} (scipy's bounded search is the less accurate one)")
    print(f"speed-up: {t_scipy / t_batched:.1f}x")


if __name__ == "__main__":
    main()
