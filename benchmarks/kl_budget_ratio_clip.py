"""How the estimator's 17-step ratio products behave at a given per-step KL, with and without a clip.

A synthetic, exact-mode model of the adversary (no training): on each of ``D`` velocity dimensions
the cell weights are the exponential tilt ``w_k ~ P_nom(k) exp(eta m_k)`` of the nominal cell masses
(``m_k`` the cell's mean in units of sigma), which shifts the noise by the same amount on every
dimension, with ``eta`` solved so that the KL summed over dimensions is the per-step budget. Noise is
drawn from the nominal kernel, and for windows of ``H = 17`` steps (the trace length of GAE at
gamma 0.99, lambda 0.95) we measure, for per-step truncations ``c``:

- ``E[W^2]``: the second moment of the product ``W = prod min(rho_i, c)`` (1 at the nominal kernel);
- ``ESS``: the normalised effective sample size ``(sum W)^2 / (N sum W^2)``;
- ``E[W]``: the mass kept (1 without a clip; below 1 means the clipped estimate is pulled toward the
  nominal kernel);
- ``shift seen``: the noise shift (in sigma, dimension 0) that the truncated, self-normalised weights
  attribute to the last step of the window, as a fraction of the adversary's real shift (1: the
  estimator sees the adversary fully; 0: it sees the nominal kernel).

Usage::

    python benchmarks/kl_budget_ratio_clip.py     # writes docs/results/kl_budget/ratio_clip.{md,json}
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "kl_budget"


def tilt(kl_total: float, dims: int, k: int = 9):
    from torchrl_tg.modules.sigma_points import nominal_cell_probs
    from torchrl_tg.objectives.diagnostics import cell_mean_offsets

    p = nominal_cell_probs(k, 1.0)
    m = cell_mean_offsets(k)

    def kl_of(eta):
        w = p * torch.exp(eta * m)
        w = w / w.sum()
        return float((w * (w / p).log()).sum()) * dims, w

    lo, hi = 0.0, 10.0
    for _ in range(100):  # bisection on eta: KL grows monotonically with it
        mid = 0.5 * (lo + hi)
        if kl_of(mid)[0] < kl_total:
            lo = mid
        else:
            hi = mid
    _, w = kl_of(0.5 * (lo + hi))
    return p, w, m


def measure(kl_total: float, clips, *, dims: int = 6, horizon: int = 17, n: int = 100_000, seed: int = 0):
    p, w, m = tilt(kl_total, dims)
    gen = torch.Generator().manual_seed(seed)
    cells = torch.multinomial(p, n * horizon * dims, replacement=True, generator=gen).view(n, horizon, dims)
    log_rho = (w / p).log()[cells].sum(-1)  # [n, H]: per-step log ratio, summed over dimensions
    last_shift = m[cells[:, -1, 0]]  # cell mean of dimension 0 at the window's last step
    true_shift = float((w * m).sum())
    rows = []
    for c in clips:
        lr = log_rho if c is None else log_rho.clamp_max(math.log(c))
        log_w = lr.sum(-1)
        wt = log_w.exp()
        ess = float((2 * log_w.logsumexp(0) - (2 * log_w).logsumexp(0)).exp() / n)
        seen = float((wt * last_shift).sum() / wt.sum()) / true_shift if true_shift > 0 else float("nan")
        rows.append({"kl_per_step": kl_total, "ratio_clip": c, "E_W2": float((wt**2).mean()),
                     "ess": ess, "E_W": float(wt.mean()), "shift_seen": seen, "shift_sigma": true_shift})
    return rows


def main() -> int:
    from torchrl_tg.objectives.kl_budget import recommended_ratio_clip

    rec = recommended_ratio_clip(0.99, 0.95)
    clips = [None, 2.0, 1.5, 1.3, rec]
    rows = [r for kl in (0.003, 0.01, 0.03, 0.1, 0.3, 1.0) for r in measure(kl, clips)]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "ratio_clip.json").write_text(json.dumps(
        {"command": "python benchmarks/kl_budget_ratio_clip.py", "dims": 6, "horizon": 17, "samples": 100_000,
         "rows": rows}, indent=2))
    lines = ["| KL per step | shift (sigma/dim) | ratio_clip | E[W^2] | ESS | E[W] | shift seen |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        c = "none" if r["ratio_clip"] is None else f"{r['ratio_clip']:.3g}"
        lines.append(f"| {r['kl_per_step']:g} | {r['shift_sigma']:.3f} | {c} | {r['E_W2']:.3g} | {r['ess']:.3g} | "
                     f"{r['E_W']:.3f} | {r['shift_seen']:.2f} |")
    (OUT / "ratio_clip.md").write_text(
        "# 17-step ratio products vs per-step KL and truncation (synthetic tilt, D = 6, K = 9)\n\n"
        "Command: `python benchmarks/kl_budget_ratio_clip.py` (see its docstring for the model).\n\n"
        + "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
