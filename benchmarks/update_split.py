"""Where the TG-PPO update's time goes against PPO's, per minibatch step (fused update, issue 24).

Builds the trainers of ``algo=ppo`` and ``algo=tg_ppo`` (``env=hopper`` by default, 1 x 2048 frames
per batch), collects and prepares one batch each, and times on one torch thread (CPU time of this
thread, ``time.thread_time_ns``; the minimum over ``--chunks`` chunks of ``--calls`` calls, after a
warm-up) the pieces of one minibatch step of ``MinibatchUpdater.update`` on a fixed minibatch:

- the agent's forward (``objective(data, idx, with_adversary=False)``, PPO's whole forward);
- the adversary's forward (``objective.adversary_loss``) and its parts, each timed alone with the
  earlier parts' outputs precomputed: row indexing, network, ``cell_log_probs``, the log-ratio gather,
  the KL, the surrogate (``transition_gradient_surrogate``), the no-grad diagnostics;
- the backward (forward + backward minus forward) of the agent's and of the joint loss sum;
- ``zero_grad``, ``clip_grad_norm_``, each player's Adam step;
- the step's bookkeeping (``_MetricMeans.add`` and the ``after_minibatch`` hooks: the KL budget's
  dual-ascent ``beta`` step);
- the whole step as the updater runs it (minibatch order fixed), and the whole update (10 epochs x
  32 minibatches) on copies of the batch, per step, alternating the two algorithms;
- the operators one minibatch dispatches (forward, backward nodes), counted by the autograd profiler.

"Python overhead" in the report is the whole step minus the sum of the timed pieces. The optimiser
steps change the weights between calls (the numbers stay finite over these few thousand steps);
nothing is written to disk but the JSON of ``--out``.

    python benchmarks/update_split.py --out docs/results/tg_cost/2026-12-20-update-profile/update_split.json
    python benchmarks/update_split.py --cprofile 1   # plus one cProfile'd update of each algorithm
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

now = time.thread_time_ns


def _min_us(fn, chunks: int, calls: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(chunks):
        t = now()
        for _ in range(calls):
            fn()
        best = min(best, (now() - t) / calls / 1e3)
    return best


def _build(algo: str, env: str, layout: str):
    import torch

    from torchrl_tg.training.build import from_config
    from torchrl_tg.training.config import compose_config

    n, frames = (int(x) for x in layout.split("x"))
    cfg = compose_config([f"env={env}", f"algo={algo}", f"collector.num_envs={n}",
                          f"collector.frames_per_batch={n * frames}", "logger=none",
                          "logger.progress_bar=false", "eval.interval=100000000"])
    trainer, _ = from_config(cfg, tempfile.mkdtemp())
    torch.set_num_threads(1)
    batch = trainer.collect()
    batch = trainer.updater.collected(trainer, batch)
    batch = trainer.updater.prepare(trainer, batch)
    return trainer, batch


def split(trainer, batch, chunks: int, calls: int) -> dict[str, float]:
    """Per-call CPU microseconds of the pieces of one minibatch step (see the module docstring)."""
    import torch

    from torchrl_tg.training.trainer import _MetricMeans

    up, obj = trainer.updater, trainer.updater.objective
    opts, schedule = trainer.optimizers, trainer.schedule
    tg = "adversary" in opts
    flat = batch.reshape(-1)
    data = up.gather(flat)
    idx = torch.randperm(flat.numel())[: trainer.minibatch_size]
    r: dict[str, float] = {}
    T = lambda fn: _min_us(fn, chunks, calls)  # noqa: E731

    def zero():
        for o in opts.values():
            o.zero_grad(set_to_none=True)

    def loss_sum(out):
        return sum(v for k, v in out.items() if k.startswith("loss_"))

    r["agent_forward"] = T(lambda: obj(data, idx, with_adversary=False))
    r["agent_forward_backward"] = T(lambda: (zero(), loss_sum(obj(data, idx, with_adversary=False)).backward()))
    r["agent_backward"] = r["agent_forward_backward"] - r["agent_forward"]
    if tg:
        adv, loss = obj.adversary, obj.loss
        r["adversary_forward"] = T(lambda: obj.adversary_loss(data, idx))
        r["joint_forward"] = T(lambda: obj(data, idx, with_adversary=True))
        r["joint_forward_backward"] = T(lambda: (zero(), loss_sum(obj(data, idx, with_adversary=True)).backward()))
        r["joint_backward"] = r["joint_forward_backward"] - r["joint_forward"]
        r["adversary_backward_extra"] = r["joint_backward"] - r["agent_backward"]
        r["adversary_forward_backward"] = T(lambda: (zero(), obj.adversary_loss(data, idx)["loss_adversary"].backward()))
        r["adversary_backward_alone"] = r["adversary_forward_backward"] - r["adversary_forward"]
        # the adversary's forward, part by part
        names = ["adversary_input", "cells", "log_ratio_offset", "behaviour_log_ratio", "transition_advantage",
                 "adversary_weight"] + (["anchor_log_ratio"] if "anchor_log_ratio" in data else [])
        r["adv.rows"] = T(lambda: [data[k][idx] for k in names])
        rows = {k: data[k][idx] for k in names}
        r["adv.network"] = T(lambda: adv.logits_from_input(rows["adversary_input"]))
        logits = adv.logits_from_input(rows["adversary_input"])
        r["adv.cell_log_probs"] = T(lambda: adv.cell_log_probs(logits))
        log_w = adv.cell_log_probs(logits)
        r["adv.log_ratio"] = T(lambda: adv.log_ratio_from_cell_log_probs(log_w, rows["cells"], rows["log_ratio_offset"]))
        log_ratio = adv.log_ratio_from_cell_log_probs(log_w, rows["cells"], rows["log_ratio_offset"])
        nominal = data["log_nominal_cell"]
        r["adv.kl"] = T(lambda: adv.kl_from_cell_log_probs(log_w, nominal))
        kl = adv.kl_from_cell_log_probs(log_w, nominal)
        anchor = rows.get("anchor_log_ratio")
        r["adv.surrogate"] = T(lambda: loss.adversary_surrogate(
            log_ratio, rows["behaviour_log_ratio"], rows["transition_advantage"], rows["adversary_weight"], kl, anchor))
        per_sample = loss.adversary_surrogate(log_ratio, rows["behaviour_log_ratio"], rows["transition_advantage"],
                                              rows["adversary_weight"], kl, anchor)

        def diag():
            with torch.no_grad():
                ratio = log_ratio.exp()
                return ratio.mean(), ratio.max(), kl.mean(), per_sample.mean()
        r["adv.diagnostics_and_mean"] = T(diag)
        # the adversary's backward, part by part (the KL and the surrogate's score term separately)
        def bw(f):
            def go():
                zero()
                f().backward()
            return go
        head = lambda: adv.cell_log_probs(adv.logits_from_input(rows["adversary_input"]))  # noqa: E731
        r["adv.fb.network_to_log_w"] = T(bw(lambda: head().sum()))
        r["adv.f.network_to_log_w"] = T(lambda: head().sum())
        r["adv.fb.log_ratio"] = T(bw(lambda: adv.log_ratio_from_cell_log_probs(
            head(), rows["cells"], rows["log_ratio_offset"]).mean()))
        r["adv.f.log_ratio"] = T(lambda: adv.log_ratio_from_cell_log_probs(
            head(), rows["cells"], rows["log_ratio_offset"]).mean())
        r["adv.fb.kl"] = T(bw(lambda: adv.kl_from_cell_log_probs(head(), nominal).mean()))
        r["adv.f.kl"] = T(lambda: adv.kl_from_cell_log_probs(head(), nominal).mean())
    # the optimiser steps on the gradient of one joint backward
    zero()
    loss_sum(obj(data, idx, with_adversary=tg)).backward()
    r["zero_grad"] = T(lambda: [o.zero_grad(set_to_none=True) for o in opts.values()])
    zero()
    loss_sum(obj(data, idx, with_adversary=tg)).backward()
    if trainer.max_grad_norm is not None:
        r["clip_grad_norm"] = T(lambda: torch.nn.utils.clip_grad_norm_(trainer.agent_params, trainer.max_grad_norm,
                                                                       foreach=True))
    r["agent_adam_step"] = T(opts["agent"].step)
    if tg:
        r["adversary_adam_step"] = T(opts["adversary"].step)
    out = obj(data, idx, with_adversary=tg)
    means = _MetricMeans()
    r["metric_means_add"] = T(lambda: means.add(out))
    hooks = trainer.hooks("after_minibatch")
    r["after_minibatch_hooks"] = T(lambda: [h(trainer, out, tg) for h in hooks])
    r["n_after_minibatch_hooks"] = len(hooks)
    beta0 = float(obj.loss.beta) if tg else None

    # the whole step, as MinibatchUpdater.update runs it
    def step():
        adversary_turn = schedule.adversary_turn(0)
        o = up.losses(data, idx, with_adversary=adversary_turn)
        for opt in opts.values():
            opt.zero_grad(set_to_none=True)
        sum(v for k, v in o.items() if k.startswith("loss_")).backward()
        up._clip_agent_grad(trainer, means)
        opts["agent"].step()
        if adversary_turn:
            opts["adversary"].step()
        up._record(trainer, means, o, adversary_turn)
    r["whole_step"] = T(step)
    if tg:
        obj.loss.beta.fill_(beta0)  # the timed hooks moved it
    return r


def op_counts(trainer, batch) -> dict[str, int]:
    """Operators dispatched by one minibatch's forward (top-level ``aten`` calls) and backward
    (autograd nodes, ``aten`` calls), from ``torch.autograd.profiler``: a count, free of load noise."""
    import torch

    up, obj = trainer.updater, trainer.updater.objective
    tg = "adversary" in trainer.optimizers
    data = up.gather(batch.reshape(-1))
    idx = torch.randperm(batch.numel())[: trainer.minibatch_size]
    counts: dict[str, int] = {}
    fns = {"agent_forward_ops": lambda: obj(data, idx, with_adversary=False),
           "joint_forward_ops": lambda: obj(data, idx, with_adversary=tg)}
    if tg:
        fns["adversary_forward_ops"] = lambda: obj.adversary_loss(data, idx)
    for name, fn in fns.items():
        with torch.autograd.profiler.profile() as prof:
            fn()
        counts[name] = sum(1 for e in prof.function_events if e.cpu_parent is None)
    for name, adv in (("agent", False), ("joint", tg)):
        out = obj(data, idx, with_adversary=adv)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        with torch.autograd.profiler.profile() as prof:
            total.backward()
        counts[f"{name}_backward_nodes"] = sum(
            1 for e in prof.function_events if e.name.startswith("autograd::engine::evaluate_function"))
        counts[f"{name}_backward_aten_ops"] = sum(1 for e in prof.function_events if e.name.startswith("aten::"))
    return counts


def whole_update(trainer, batch, reps_out: list[float]) -> None:
    """Appends the CPU microseconds per minibatch step of one whole update (on a copy of ``batch``)."""
    steps = trainer.num_epochs * -(-batch.numel() // trainer.minibatch_size)
    copy = batch.clone()
    t = now()
    trainer.updater.update(trainer, copy)
    reps_out.append((now() - t) / steps / 1e3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--layout", default="1x2048", help="envs x frames per env per batch")
    p.add_argument("--chunks", type=int, default=15)
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--updates", type=int, default=3, help="whole updates per algorithm (alternating)")
    p.add_argument("--cprofile", type=int, default=0, help="cProfile one update per algorithm and print the top")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    import torch

    built = {algo: _build(algo, a.env, a.layout) for algo in ("ppo", "tg_ppo")}
    result: dict = {"env": a.env, "layout": a.layout, "chunks": a.chunks, "calls": a.calls,
                    "torch_threads": torch.get_num_threads(), "split_us": {}, "update_us_per_step": {}}
    for algo, (trainer, batch) in built.items():
        result["split_us"][algo] = split(trainer, batch, a.chunks, a.calls)
    result["op_counts"] = {algo: op_counts(*tb) for algo, tb in built.items()}
    ups: dict[str, list[float]] = {k: [] for k in built}
    for rep in range(a.updates):
        for algo in (list(built) if rep % 2 == 0 else list(reversed(built))):
            whole_update(*built[algo], ups[algo])
    result["update_us_per_step"] = {k: {"all": v, "min": min(v)} for k, v in ups.items()}
    if a.cprofile:
        for algo, (trainer, batch) in built.items():
            prof = cProfile.Profile()
            copy = batch.clone()
            prof.enable()
            trainer.updater.update(trainer, copy)
            prof.disable()
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(25)
            print(f"== cProfile, one update, {algo}\n{s.getvalue()}")
    for algo, r in result["split_us"].items():
        print(f"== {algo}")
        for k, v in r.items():
            print(f"  {k:32s} {v:9.1f}")
        print(f"  {'whole update / step':32s} {result['update_us_per_step'][algo]['min']:9.1f}")
        print(f"  op counts: {result['op_counts'][algo]}")
    for trainer, _ in built.values():
        trainer.close()
    print(json.dumps(result))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
