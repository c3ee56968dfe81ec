"""A bit-changing design for the adversarial collection step, timed cold: the adversary's call in NumPy.

    python docs/results/tg_cost/2026-12-20-floor/numpy_adversary_prototype.py [--root CHECKOUT] --rounds 6

Issue 24's floor needs to know what the collection could give if the method's bits may change. The
adversary's call inside a rollout costs ~2.3x its hot time because its ~21 ATen ops and ~54
Python/C calls run on cold caches after every env step (``in_loop_cost.py``). This prototype runs
the same draw (the same distribution, not the same bits) with no torch op per step:

- ``numpy``: per rollout, the MLP's weights as float32 NumPy arrays (transposed, contiguous); per
  step ``np.concatenate``, three ``x @ W + b`` with ``np.tanh``, the float64 log-softmax as
  ``l - max``, ``exp``, normalised cumulative sum, the two uniforms from a NumPy ``Generator``
  into a reused buffer, the package's NumPy cell choice, and the truncated-normal draw with
  ``scipy.special.ndtri`` (the package's table and edge handling);
- ``numpy, uniforms per batch``: the same, the uniforms of the whole batch drawn once per rollout
  (a ``[T, 2, D]`` block; one slice per step).

It checks that the numpy draw's distribution matches the plan's (cell frequencies over 20,000 draws
at random last-layer weights; the logits' max abs difference), then times, as
``trim_prototype.py`` does, hot and cold (after one untimed policy call and one Hopper-v5
``env.step``), versions alternating by round. Prototype only: not in the package.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--root", default=str(Path(__file__).resolve().parents[4]))
p.add_argument("--rounds", type=int, default=6)
p.add_argument("--out", default=None)
a = p.parse_args()
sys.path.insert(0, a.root)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import scipy.special  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from torchrl_tg.collectors.vector import _StepInputs  # noqa: E402
from torchrl_tg.modules.sigma_points import select_cells_cpu  # noqa: E402
from torchrl_tg.training.build import from_config  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402

torch.set_num_threads(1)
tt = time.thread_time_ns
cfg = compose_config(["env=hopper", "algo=tg_ppo", "collector.num_envs=1", "collector.frames_per_batch=2048",
                      "logger=none"])
trainer, _ = from_config(cfg, tempfile.mkdtemp())
torch.set_num_threads(1)
col = trainer.collector
col.rollout()
lean, source = col._lean, col._noise_source
torch.set_grad_enabled(False)


class NumpyAdversary:
    def __init__(self, plan, per_batch: bool, steps: int = 2048):
        self.plan = plan
        self.layers = []
        for fn, args in plan.layers:
            if fn is F.linear:
                w, b = args
                self.layers.append((np.ascontiguousarray(w.numpy().T), b.numpy().copy()))
            else:
                self.layers.append(None)  # tanh (the project's MLPs; checked below)
        self.rng = np.random.default_rng(0)
        D = plan.shape_dk[0]
        self.u = np.empty((2, 1, D))
        self.per_batch = per_batch
        self.block = self.rng.random((steps, 2, 1, D)) if per_batch else None
        self.t = 0
        st = plan.tables.stacked
        self.table = st

    def __call__(self, inputs):
        pl = self.plan
        obs, action = inputs["observation_normalized"].numpy(), inputs["action"].numpy()
        h = np.concatenate([obs, action], -1)
        for layer in self.layers:
            if layer is None:
                np.tanh(h, out=h)
            else:
                w, b = layer
                h = h @ w
                h += b
        logits = h.reshape(h.shape[:-1] + pl.shape_dk).astype(np.float64)
        logits -= logits.max(-1, keepdims=True)
        np.exp(logits, out=logits)
        cdf = np.cumsum(logits, -1, out=logits)
        if self.per_batch:
            u = self.block[self.t % len(self.block)]
            self.t += 1
        else:
            u = self.rng.random(out=self.u)
        cells = select_cells_cpu(cdf, u[0], pl.k)
        a_, b_, cdf_a, width, signed_std, lo, hi = self.table[:, cells]
        x = scipy.special.ndtri(u[1] * width + cdf_a)
        np.minimum(x, b_, out=x)
        np.maximum(x, a_, out=x)
        x *= signed_std
        out = x.astype(np.float32)
        wide = out.astype(np.float64)
        if np.any(wide <= lo) or np.any(wide > hi):
            out = np.where(wide <= lo, np.nextafter(out, np.float32(np.inf)), out)
            out = np.where(out.astype(np.float64) > hi, np.nextafter(out, np.float32(-np.inf)), out)
        return torch.from_numpy(out)


obs = torch.from_numpy(col._obs.copy())
with lean.frozen(), source.frozen():
    out = col._policy_outputs(obs[0])
    plan = source._plan
    assert all(fn is F.linear or getattr(fn, "__self__", None).__class__ is torch.nn.Tanh for fn, _ in plan.layers)
    np_a, np_b = NumpyAdversary(plan, False), NumpyAdversary(plan, True, steps=4096)
    # the distribution check: a random last layer, one fixed input, 20,000 draws each
    last = [m for m in source.adversary.network if isinstance(m, torch.nn.Linear)][-1]
    saved_w = last.weight.clone()
    rng = torch.Generator().manual_seed(1)
    last.weight.copy_(torch.randn(last.weight.shape, generator=rng) * 0.5)
    check = NumpyAdversary(plan, False)
    inp = _StepInputs(col._obs, col._nominal, out, True)
    grid = plan.tables.stacked[5:7]  # cell edges: lo, hi
    def cells_of(x):
        return ((x.numpy().astype(np.float64)[..., None] > grid[0]) & (x.numpy().astype(np.float64)[..., None] <= grid[1])).argmax(-1)
    ref = np.stack([cells_of(plan(inp)) for _ in range(20000)])
    got = np.stack([cells_of(check(inp)) for _ in range(20000)])
    K = plan.k
    freq_ref = np.stack([(ref[..., d] == k).mean() for d in range(ref.shape[-1]) for k in range(K)])
    freq_got = np.stack([(got[..., d] == k).mean() for d in range(got.shape[-1]) for k in range(K)])
    x_t = torch.cat([inp["observation_normalized"], inp["action"]], -1)
    lt = x_t
    for fn, args in plan.layers:
        lt = fn(lt, *args)
    hn = x_t.numpy()
    for layer in check.layers:
        if layer is None:
            hn = np.tanh(hn)
        else:
            hn = hn @ layer[0] + layer[1]
    dist = {"max_abs_cell_frequency_difference": float(np.abs(freq_ref - freq_got).max()),
            "max_cell_frequency": float(freq_ref.max()),
            "logits_max_abs_difference": float(np.abs(lt.numpy() - hn).max())}
    last.weight.copy_(saved_w)
    print("distribution check:", dist, flush=True)

    genv = gym.make("Hopper-v5")
    genv.reset(seed=0)
    act = genv.action_space.sample()

    def cold_prefix():
        lean({"observation": obs[0]}, col._interaction)
        _, _, term, trunc, _ = genv.step(act)
        if term or trunc:
            genv.reset()

    versions = {"plan": plan, "numpy": np_a, "numpy, uniforms per batch": np_b}
    res = {}
    for r in range(a.rounds):
        names = list(versions) if r % 2 == 0 else list(versions)[::-1]
        for mode in ("hot", "cold"):
            for name in names:
                fn = versions[name]
                inp = _StepInputs(col._obs, col._nominal, out, True)
                ts = []
                for _ in range(2048):
                    if mode == "cold":
                        cold_prefix()
                    c = tt()
                    fn(inp)
                    ts.append(tt() - c)
                res.setdefault(f"{mode}: {name}", []).extend(ts)
        print(f"round {r} done", flush=True)
torch.set_grad_enabled(True)
summary = {}
for k, ts in res.items():
    s = sorted(ts)
    summary[k] = {"min": s[0] / 1e3, "p10": s[len(s) // 10] / 1e3, "median": statistics.median(s) / 1e3,
                  "mean": statistics.fmean(s) / 1e3}
print(f"{'CPU us per call':34s} {'min':>7s} {'p10':>7s} {'median':>7s} {'mean':>7s}")
for k, v in summary.items():
    print(f"{k:34s} {v['min']:7.1f} {v['p10']:7.1f} {v['median']:7.1f} {v['mean']:7.1f}")
if a.out:
    Path(a.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                       "load_average": os.getloadavg(), "distribution_check": dist,
                                       "cpu_us": summary}, indent=1) + "\n")
col.shutdown()
