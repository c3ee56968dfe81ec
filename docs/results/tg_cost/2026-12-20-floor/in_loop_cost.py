"""Why the adversary's call costs more inside a rollout than in a hot loop (issue 24).

    python docs/results/tg_cost/2026-12-20-floor/in_loop_cost.py [--root CHECKOUT] --rounds 4 --out in_loop_cost.json

``algo=tg_ppo env=hopper``, 1 env x 2048 (the trainer's own collector, adversarial collection),
one torch thread. Every call below is timed on its own (``time.thread_time_ns`` and
``time.perf_counter_ns`` around it), and the per-call distribution is kept (min, 10th
percentile, median, mean), in one process, the modes taking turns round by round:

- ``hot``: the adversary's per-rollout plan (``AdversaryNoiseSource`` inside ``frozen()``) called
  2,048 times in a row on one step's inputs (what ``benchmarks/collection_split.py`` reports as
  "adversary (plan)", there as the minimum of chunk means);
- ``after policy``: the same call, each preceded by one policy call (the plan, not timed);
- ``after env step``: the same call, each preceded by one Hopper-v5 ``env.step`` of a separate
  gymnasium env (MuJoCo's C code and NumPy between two calls, not timed);
- ``after policy + env step``: both before each call;
- ``in rollout``: the calls of a real ``VectorCollector.rollout`` (the source wrapped; the wrapper
  is a plain attribute lookup and the two timer reads), plus the whole ``_draw_noise`` around it
  and the policy's call, and the rollout's garbage collections (``gc.callbacks``);
- ``in rollout, gc off``: the same with ``gc.disable()`` during the rollout;
- ``timer only``: an empty call between the timer reads (the timers' own cost, subtracted nowhere).

It also counts the torch operators one adversary call dispatches (``TorchDispatchMode``: the
ATen ops that reach a kernel) and the Python-level calls (``sys.setprofile``) in and outside a
rollout. No package change: it reads the collector's private parts, as the other split scripts do.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--root", default=str(Path(__file__).resolve().parents[4]), help="the checkout to import")
p.add_argument("--rounds", type=int, default=4)
p.add_argument("--envs", type=int, default=1)
p.add_argument("--out", default=None)
a = p.parse_args()
sys.path.insert(0, a.root)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from torch.utils._python_dispatch import TorchDispatchMode  # noqa: E402

from torchrl_tg.training.build import from_config  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402

torch.set_num_threads(1)
tt, pc = time.thread_time_ns, time.perf_counter_ns
N = a.envs


def collector():
    cfg = compose_config(["env=hopper", "algo=tg_ppo", f"collector.num_envs={N}",
                          "collector.frames_per_batch=2048", "logger=none"])
    trainer, _ = from_config(cfg, tempfile.mkdtemp())
    torch.set_num_threads(1)
    return trainer.collector


col = collector()
col.rollout()  # reset, first batch, warm
lean, source = col._lean, col._noise_source


class Timed:
    """The noise source with each call timed (delegates ``frozen``, ``std``, ``accepts_mappings``)."""

    accepts_mappings = True

    def __init__(self, inner):
        self.inner, self.cpu, self.wall = inner, [], []

    def frozen(self):
        return self.inner.frozen()

    @property
    def std(self):
        return self.inner.std

    def __call__(self, inputs):
        c, w = tt(), pc()
        out = self.inner(inputs)
        self.cpu.append(tt() - c)
        self.wall.append(pc() - w)
        return out


def stats(ns: list[int]) -> dict:
    s = sorted(ns)
    return {"min": s[0] / 1e3, "p10": s[len(s) // 10] / 1e3, "median": statistics.median(s) / 1e3,
            "mean": statistics.fmean(s) / 1e3, "n": len(s)}


# one step's inputs, as the rollout gives them (the policy's outputs of a real observation)
obs = torch.from_numpy(col._obs.copy())
with lean.frozen(), source.frozen():
    torch.set_grad_enabled(False)
    out = col._policy_outputs(obs[0] if N == 1 else obs)
inputs = {k: (v.unsqueeze(0) if N == 1 else v) for k, v in out.items() if k != "observation"}
inputs["observation"] = obs
genv = gym.make("Hopper-v5")
genv.reset(seed=0)
act = genv.action_space.sample()


def loop(before, calls=2048):
    cpu, wall = [], []
    with lean.frozen(), source.frozen():
        for _ in range(calls):
            before()
            c, w = tt(), pc()
            source(inputs)
            cpu.append(tt() - c)
            wall.append(pc() - w)
    return cpu, wall


def nothing():
    pass


def policy():
    col._policy_outputs(obs[0] if N == 1 else obs)


def env_step():
    _, _, term, trunc, _ = genv.step(act)
    if term or trunc:
        genv.reset()


def both():
    policy()
    env_step()


def timer_only(calls=2048):
    cpu, wall = [], []
    for _ in range(calls):
        c, w = tt(), pc()
        nothing()
        cpu.append(tt() - c)
        wall.append(pc() - w)
    return cpu, wall


gc_time = []


def gc_cb(phase, info):
    if phase == "start":
        gc_cb.t = pc()
    else:
        gc_time.append((info["generation"], pc() - gc_cb.t))


def rollout(gc_off: bool):
    timed = Timed(source)
    draw_cpu, pol_cpu = [], []
    orig_draw, orig_pol = col._draw_noise, col._policy_outputs

    def draw(fn):
        c = tt()
        r = orig_draw(fn)
        draw_cpu.append(tt() - c)
        return r

    def pol(o):
        c = tt()
        r = orig_pol(o)
        pol_cpu.append(tt() - c)
        return r

    col._noise_source, col._draw_noise, col._policy_outputs = timed, draw, pol
    gc_time.clear()
    gc.callbacks.append(gc_cb)
    if gc_off:
        gc.disable()
    c, w = tt(), pc()
    try:
        col.rollout()
    finally:
        total_cpu, total_wall = tt() - c, pc() - w
        gc.enable()
        gc.callbacks.remove(gc_cb)
        col._noise_source = source
        del col._draw_noise, col._policy_outputs  # back to the class's methods
    return {"adversary": (timed.cpu, timed.wall), "draw": draw_cpu, "policy": pol_cpu,
            "rollout_cpu_us_per_step": total_cpu / 1e3 / (2048 // N), "rollout_wall_us_per_step": total_wall / 1e3 / (2048 // N),
            "gc": {"collections": len(gc_time), "by_gen": {g: sum(1 for x, _ in gc_time if x == g) for g in (0, 1, 2)},
                   "wall_us_per_step": sum(t for _, t in gc_time) / 1e3 / (2048 // N)}}


def count_ops():
    """ATen ops per adversary call and per policy call, and Python calls per adversary call."""
    class Count(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.ops = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.ops.append(str(func.overloadpacket.__name__))
            return func(*args, **(kwargs or {}))

    res = {}
    with lean.frozen(), source.frozen():
        for name, fn in (("adversary", lambda: source(inputs)), ("policy", policy)):
            with Count() as m:
                fn()
            res[f"{name}_aten_ops"] = len(m.ops)
            res[f"{name}_aten_op_names"] = m.ops
            n = [0]

            def prof(frame, event, arg, n=n):
                if event in ("call", "c_call"):
                    n[0] += 1
            sys.setprofile(prof)
            fn()
            sys.setprofile(None)
            res[f"{name}_python_and_c_calls"] = n[0]
    return res


modes = {"hot": lambda: loop(nothing), "after policy": lambda: loop(policy),
         "after env step": lambda: loop(env_step), "after policy + env step": lambda: loop(both),
         "timer only": timer_only}
acc: dict[str, dict[str, list]] = {}
rollout_acc: dict[str, list] = {}
torch.set_grad_enabled(False)
for r in range(a.rounds):
    names = list(modes) + ["in rollout", "in rollout, gc off"]
    if r % 2:
        names.reverse()
    for name in names:
        if name.startswith("in rollout"):
            res = rollout(gc_off=name.endswith("gc off"))
            cpu, wall = res["adversary"]
            d = acc.setdefault(name, {"cpu": [], "wall": []})
            d["cpu"] += cpu
            d["wall"] += wall
            acc.setdefault(name + ": whole _draw_noise", {"cpu": [], "wall": []})["cpu"] += res["draw"]
            acc.setdefault(name + ": policy call", {"cpu": [], "wall": []})["cpu"] += res["policy"]
            rollout_acc.setdefault(name, []).append(
                {k: res[k] for k in ("rollout_cpu_us_per_step", "rollout_wall_us_per_step", "gc")})
        else:
            cpu, wall = modes[name]()
            d = acc.setdefault(name, {"cpu": [], "wall": []})
            d["cpu"] += cpu
            d["wall"] += wall
    print(f"round {r} done", flush=True)
# the policy alone, hot (for the policy's in-rollout ratio)
pol_hot = []
with lean.frozen(), source.frozen():
    for _ in range(2048):
        c = tt()
        policy()
        pol_hot.append(tt() - c)
torch.set_grad_enabled(True)

result = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "root": a.root, "num_envs": N,
          "machine": platform.machine(), "torch": torch.__version__, "load_average": os.getloadavg(),
          "cpu_us": {k: stats(v["cpu"]) for k, v in acc.items()},
          "wall_us": {k: stats(v["wall"]) for k, v in acc.items() if v["wall"]},
          "policy hot cpu_us": stats(pol_hot), "rollouts": rollout_acc, **count_ops()}
print(f"{'CPU us per call':40s} {'min':>7s} {'p10':>7s} {'median':>7s} {'mean':>7s}")
for k, v in result["cpu_us"].items():
    print(f"{k:40s} {v['min']:7.1f} {v['p10']:7.1f} {v['median']:7.1f} {v['mean']:7.1f}")
v = result["policy hot cpu_us"]
print(f"{'policy call, hot':40s} {v['min']:7.1f} {v['p10']:7.1f} {v['median']:7.1f} {v['mean']:7.1f}")
for k, rs in rollout_acc.items():
    print(k, [(round(x["rollout_cpu_us_per_step"], 1), x["gc"]["collections"], round(x["gc"]["wall_us_per_step"], 2)) for x in rs])
print("aten ops: adversary", result["adversary_aten_ops"], result["adversary_aten_op_names"])
print("aten ops: policy", result["policy_aten_ops"], result["policy_aten_op_names"])
print("python+C calls: adversary", result["adversary_python_and_c_calls"], "policy", result["policy_python_and_c_calls"])
if a.out:
    Path(a.out).write_text(json.dumps(result, indent=1) + "\n")
col.shutdown()
