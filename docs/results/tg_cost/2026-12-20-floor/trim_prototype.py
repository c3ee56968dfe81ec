"""What the adversary call's remaining same-bits op cuts are worth, cold and hot (issue 24).

    python docs/results/tg_cost/2026-12-20-floor/trim_prototype.py [--root CHECKOUT] --rounds 6

``algo=tg_ppo env=hopper``, 1 env (the trainer's collector, adversarial collection), one torch
thread. Three versions of one step's adversary call, on one step's inputs as the rollout passes
them (``_StepInputs``: the policy's unbatched outputs, unsqueezed when read):

- ``plan``: the package's ``AdversaryNoiseSource`` inside ``frozen()`` (HEAD);
- ``trim A``: the same operations with the three weight transposes taken once per plan
  (``torch.addmm(bias, x, weight_t)``: what ``F.linear`` dispatches for a 2-D input with a bias,
  without its ``t`` per call) and the logits reshaped with ``view`` (the same lookups and checks);
- ``trim B``: A, and the cumulative weights summed in NumPy (``np.cumsum`` into a reused buffer:
  a sequential float64 sum, as torch's CPU ``cumsum``) and the truncated-normal draw's edge check
  as two ``np.any`` calls without the ``|``.

First it checks that A and B give the plan's noise bitwise and leave the generator in the same
state (2,000 steps of random inputs, a fresh generator state per step); then it times each
version per call (CPU ``thread_time_ns``), hot (2,048 calls in a row) and cold (each call preceded,
untimed, by one policy call and one Hopper-v5 ``env.step``: what the rollout does between two
calls), the versions taking turns round by round. Prototype only: not in the package.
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
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from torchrl_tg.collectors.vector import _StepInputs  # noqa: E402
from torchrl_tg.modules.sigma_points import _NUMPY_DTYPES, select_cells_cpu  # noqa: E402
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


def truncated_b(cell, u, t, dtype):
    """``_truncated_normal_in_cell_cpu`` with the edge check as two ``np.any`` (same values)."""
    a_, b_, cdf_a, width, signed_std, lo, hi = t.stacked[:, cell]
    p_ = u * width
    p_ += cdf_a
    x = torch.special.ndtri(torch.from_numpy(p_)).numpy()
    np.minimum(x, b_, out=x)
    np.maximum(x, a_, out=x)
    x *= signed_std
    np_dtype = _NUMPY_DTYPES[dtype]
    out = x.astype(np_dtype)
    wide = out.astype(np.float64) if np_dtype is not np.float64 else out
    if np.any(wide <= lo) or np.any(wide > hi):
        below = wide <= lo
        if below.any():
            out = np.where(below, np.nextafter(out, np_dtype(np.inf)), out)
            wide = out.astype(np.float64)
        above = wide > hi
        if above.any():
            out = np.where(above, np.nextafter(out, np_dtype(-np.inf)), out)
    return torch.from_numpy(np.ascontiguousarray(out))


class Trim:
    def __init__(self, plan, numpy_cumsum: bool):
        self.plan, self.numpy_cumsum = plan, numpy_cumsum
        self.steps = []
        for fn, args in plan.layers:
            if fn is F.linear:
                w, b = args
                self.steps.append((True, w.t(), b))
            else:
                self.steps.append((False, fn, None))
        self.buf = {}

    def __call__(self, inputs):
        pl = self.plan
        obs, action = inputs.get(pl.key, None), inputs.get(pl.action_key, None)
        if (obs is None or action is None or obs.dtype is not pl.out_dtype or action.dtype is not obs.dtype
                or obs.shape[:-1] != action.shape[:-1] or obs.shape[-1] + action.shape[-1] != pl.width):
            return None
        h = torch.cat([obs, action], -1)
        for lin, x, b in self.steps:
            h = torch.addmm(b, h, x) if lin else x(h)
        shape = h.shape[:-1] + pl.shape_dk
        logits = h.view(shape)
        key = shape[:-1]
        bufs = self.buf.get(key)
        if bufs is None:
            both = torch.empty((2, *key), dtype=torch.float64)
            cdf_np = np.empty(shape, np.float64)
            bufs = self.buf[key] = (both, both[0].numpy(), both[1].numpy(), cdf_np)
        both, u_cells, u_in, cdf_np = bufs
        e = torch.log_softmax(logits, -1, dtype=torch.float64).exp_()
        if self.numpy_cumsum:
            cdf = np.cumsum(e.numpy(), -1, out=cdf_np)
        else:
            cdf = e.cumsum(-1).numpy()
        both.uniform_(generator=pl.generator)
        cells = select_cells_cpu(cdf, u_cells, pl.k)
        return truncated_b(cells, u_in, pl.tables, pl.out_dtype)


obs = torch.from_numpy(col._obs.copy())
with lean.frozen(), source.frozen():
    out = col._policy_outputs(obs[0])
    plan = source._plan
    trim_a, trim_b = Trim(plan, False), Trim(plan, True)
    # bitwise check on random steps (the action and normalised observation replaced in place)
    g = plan.generator  # None: torch's global generator (the trainer's default)
    get_state = g.get_state if g is not None else torch.get_rng_state
    set_state = g.set_state if g is not None else torch.set_rng_state
    rng = torch.Generator().manual_seed(1)
    mism = 0
    for _ in range(2000):
        out["observation_normalized"].copy_(torch.randn(out["observation_normalized"].shape, generator=rng) * 3)
        out["action"].copy_(torch.randn(out["action"].shape, generator=rng))
        # vary the last layer so that the kernel moves away from nominal
        inp = _StepInputs(col._obs, col._nominal, out, True)
        state = get_state()
        ref = plan(inp)
        ref_state = get_state()
        for v in (trim_a, trim_b):
            set_state(state)
            got = v(inp)
            mism += int(not (torch.equal(got, ref) and torch.equal(get_state(), ref_state)))
        set_state(ref_state)
    # a trained-looking last layer: random weights (the check again, 500 steps)
    last = [m for m in source.adversary.network if isinstance(m, torch.nn.Linear)][-1]
    saved = last.weight.clone()
    last.weight.copy_(torch.randn(last.weight.shape, generator=rng) * 0.5)
    for _ in range(500):
        out["observation_normalized"].copy_(torch.randn(out["observation_normalized"].shape, generator=rng) * 3)
        inp = _StepInputs(col._obs, col._nominal, out, True)
        state = get_state()
        ref = plan(inp)
        ref_state = get_state()
        for v in (trim_a, trim_b):
            set_state(state)
            got = v(inp)
            mism += int(not (torch.equal(got, ref) and torch.equal(get_state(), ref_state)))
        set_state(ref_state)
    last.weight.copy_(saved)
    print("bitwise mismatches over 2,500 steps x 2 versions:", mism, flush=True)

    genv = gym.make("Hopper-v5")
    genv.reset(seed=0)
    act = genv.action_space.sample()

    def cold_prefix():
        lean({"observation": obs[0]}, col._interaction)
        _, _, term, trunc, _ = genv.step(act)
        if term or trunc:
            genv.reset()

    versions = {"plan": plan, "trim A": trim_a, "trim B": trim_b}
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
print(f"{'CPU us per call':22s} {'min':>7s} {'p10':>7s} {'median':>7s} {'mean':>7s}")
for k, v in summary.items():
    print(f"{k:22s} {v['min']:7.1f} {v['p10']:7.1f} {v['median']:7.1f} {v['mean']:7.1f}")
if a.out:
    Path(a.out).write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                       "load_average": os.getloadavg(), "bitwise_mismatches": mism,
                                       "cpu_us": summary}, indent=1) + "\n")
col.shutdown()
