"""Where a collected step's time goes: the policy's and the adversary's calls, and their parts.

    python benchmarks/collection_split.py --envs 1 8 --out docs/results/tg_cost/<date>/collection_split.json

For ``train.py algo=tg_ppo env=hopper`` (the trainer's own collector, adversarial collection) with
``--envs`` environments, it times in one process, alternating:

- ``rollout``: whole ``VectorCollector`` rollouts of PPO, TG-PPO (adversarial collection) and TG-PPO
  with nominal collection, per frame, and within TG-PPO's rollouts the policy call, the noise draw
  (the adversary), the batched env step and its noise write, the rest of the loop;
- ``calls``: one step's policy call and adversary call, on the usual path (modules called,
  distributions built per step) and inside the rollout's ``frozen()`` plans
  (``LeanPolicy.frozen``, ``AdversaryNoiseSource.frozen``), and the adversary's parts: network input
  (concatenation), network (the MLP), cell sampling (log-softmax, cumulative weights, uniforms, the
  cell choice and the truncated-normal draw) and the rest (bookkeeping: lookups, checks, reshapes).

Times are CPU seconds of this thread (``time.thread_time``), minima over repetitions for the call
timings (``--reps`` chunks of ``--calls`` calls; a busy machine mostly adds to the slow chunks) and
medians for the rollouts. The rollout's in-loop split adds a timer call around each part.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from torchrl_tg.modules.sigma_points import _truncated_normal_in_cell_cpu, select_cells_cpu  # noqa: E402
from torchrl_tg.training.build import from_config  # noqa: E402
from torchrl_tg.training.config import compose_config  # noqa: E402

now = time.thread_time_ns


def _collector(n: int, algo: str, extra=()):
    cfg = compose_config(["env=hopper", f"algo={algo}", f"collector.num_envs={n}", "collector.frames_per_batch=2048",
                          "logger=none", *extra])
    trainer, models = from_config(cfg, tempfile.mkdtemp())
    torch.set_num_threads(1)
    return trainer.collector, models


def _min_us(fn, reps: int, calls: int) -> float:
    best = float("inf")
    for _ in range(reps):
        for _ in range(10):
            fn()
        t = now()
        for _ in range(calls):
            fn()
        best = min(best, (now() - t) / calls / 1e3)
    return best


def time_calls(n: int, reps: int, calls: int) -> dict:
    """Per-call CPU microseconds (minima) of the policy and the adversary, usual path and plans."""
    col, models = _collector(n, "tg_ppo")
    lean, source = col._lean, col._noise_source
    obs = torch.randn(n, col.obs_dim) * 3
    obs_in = obs[0] if n == 1 else obs
    torch.set_grad_enabled(False)
    out = col._policy_outputs(obs_in)
    inputs = {k: (v.unsqueeze(0) if n == 1 else v) for k, v in out.items() if k != "observation"}
    inputs["observation"] = obs

    def policy():
        return col._policy_outputs(obs_in)

    def adversary():
        return source(inputs)

    res = {"policy (usual path)": _min_us(policy, reps, calls), "adversary (usual path)": _min_us(adversary, reps, calls)}
    if not hasattr(lean, "frozen"):  # a checkout from before the plans (run from its own benchmarks/)
        torch.set_grad_enabled(True)
        col.shutdown()
        return res
    with lean.frozen(), source.frozen():
        res["policy (plan)"] = _min_us(policy, reps, calls)
        res["adversary (plan)"] = _min_us(adversary, reps, calls)
        plan = source._plan
        norm, action = inputs["observation_normalized"], inputs["action"]
        x = torch.cat([norm, action], -1)

        def network():
            h = x
            for fn, args in plan.layers:
                h = fn(h, *args)
            return h

        logits = network().unflatten(-1, plan.shape_dk)
        both = torch.empty((2, *logits.shape[:-1]), dtype=torch.float64)

        def sampling():
            cdf = torch.log_softmax(logits, -1, dtype=torch.float64).exp_().cumsum(-1)
            both.uniform_()
            cells = select_cells_cpu(cdf.numpy(), both[0].numpy(), plan.k)
            return _truncated_normal_in_cell_cpu(cells, both[1], plan.tables, plan.std, plan.out_dtype)

        res["adversary (plan): network input"] = _min_us(lambda: torch.cat([norm, action], -1), reps, calls)
        res["adversary (plan): network"] = _min_us(network, reps, calls)
        res["adversary (plan): cell sampling"] = _min_us(sampling, reps, calls)
        res["adversary (plan): rest"] = res["adversary (plan)"] - sum(
            res[f"adversary (plan): {k}"] for k in ("network input", "network", "cell sampling"))
    torch.set_grad_enabled(True)
    col.shutdown()
    return res


def time_rollouts(n: int, reps: int) -> dict:
    """Per-frame CPU microseconds (medians) of whole rollouts, and TG-PPO's in-loop split."""
    cols = {"PPO": _collector(n, "ppo")[0], "TG-PPO": _collector(n, "tg_ppo")[0],
            "TG-PPO (nominal collection)": _collector(n, "tg_ppo", ["adversary.collection=nominal"])[0]}
    acc: dict[str, int] = {}

    def timed(name, fn):
        def wrapper(*a, **k):
            t = now()
            r = fn(*a, **k)
            acc[name] = acc.get(name, 0) + now() - t
            return r
        return wrapper

    split_col = cols["TG-PPO"]
    for col in cols.values():
        col.rollout()  # reset, first batch
    split_col._policy_outputs = timed("policy call", split_col._policy_outputs)
    split_col._draw_noise = timed("noise draw (adversary)", split_col._draw_noise)
    stepper = split_col._stepper
    stepper.step = timed("env step", stepper.step)
    stepper.perturb = timed("noise write", stepper.perturb)
    per_frame: dict[str, list[float]] = {}
    split: dict[str, list[float]] = {}
    for _ in range(reps):
        for name, col in cols.items():
            acc.clear()
            t = now()
            col.rollout()
            total = (now() - t) / 1e3 / 2048
            per_frame.setdefault(name, []).append(total)
            if col is split_col:
                parts = {k: v / 1e3 / 2048 for k, v in acc.items()}
                parts["rest of the loop"] = total - sum(parts.values())
                for k, v in parts.items():
                    split.setdefault(k, []).append(v * n)  # per step of the n envs
    for col in cols.values():
        col.shutdown()
    return {"us_per_frame": {k: statistics.median(v) for k, v in per_frame.items()},
            "tg_ppo_us_per_step": {k: statistics.median(v) for k, v in split.items()}}


def run(envs=(1, 8), *, reps: int = 30, calls: int = 200, rollout_reps: int = 3, out: str | None = None) -> dict:
    result = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.machine(),
              "load_average": os.getloadavg(), "torch": torch.__version__, "by_num_envs": {}}
    for n in envs:
        result["by_num_envs"][n] = {"calls_us": time_calls(n, reps, calls), "rollouts": time_rollouts(n, rollout_reps)}
    result["load_average_end"] = os.getloadavg()
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(result, indent=1) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--envs", type=int, nargs="+", default=[1, 8])
    p.add_argument("--reps", type=int, default=30)
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--rollout-reps", type=int, default=3)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    res = run(a.envs, reps=a.reps, calls=a.calls, rollout_reps=a.rollout_reps, out=a.out)
    for n, r in res["by_num_envs"].items():
        print(f"== {n} env(s) x {2048 // n} steps")
        for k, v in r["calls_us"].items():
            print(f"  {k:38s} {v:7.1f} us")
        for k, v in r["rollouts"]["us_per_frame"].items():
            print(f"  rollout {k:30s} {v:7.1f} us/frame")
        for k, v in r["rollouts"]["tg_ppo_us_per_step"].items():
            print(f"  TG-PPO step: {k:26s} {v:7.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
