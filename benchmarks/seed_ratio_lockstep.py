"""A seed group against one single-seed run, in two fresh processes that take turns batch by batch.

``seed_batching.py`` times each configuration in its own fresh process, one after the other; on a
VM whose speed drifts by tens of percent within a minute, its ratios scatter by that much.
``seed_ratio_inprocess.py`` cancels the drift by interleaving both runs' batches in one process,
but then both share one interpreter, allocator and cache history, which is not how a user runs
them. Here each run has its own fresh process, as ``python train.py`` and
``python train.py num_seeds=S`` would, and the parent makes them take turns: it tells one child to
train one batch, waits for its CPU time (``time.process_time``, one torch thread), then the other;
the order alternates (single, group, group, single, ...) so a linear drift cancels in each pair of
repetitions. Only one child computes at a time; the other waits on a pipe. ``--pairs`` fresh
process pairs per S show whether fresh processes differ among themselves (allocation, cache
placement) beyond the machine's drift.

    python benchmarks/seed_ratio_lockstep.py ALGO ENV S [S ...] --pairs 3 --reps 6 --frames-per-batch 2048

Prints one JSON line per process pair (each repetition's single and group frames per CPU-second
and their ratio), then one summary line per S (the median of all repetitions' ratios with a 95%
bootstrap interval, the ratio of aggregate rates, the pairs' medians); ``--out FILE`` appends the
same lines to a JSON-lines file, and ``--summarize FILE`` prints its summaries again.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from seed_configs import group_overrides

ROOT = Path(__file__).resolve().parents[1]

#: the child: builds the run as train.py does (from_config / build_group), trains one warm-up batch,
#: then one batch per "step" line on stdin, answering each with its CPU and wall seconds
_CHILD = r"""
import contextlib, io, json, sys, tempfile, time, warnings
warnings.filterwarnings("ignore")
spec = json.loads(sys.argv[1])
sys.path.insert(0, spec["root"])
import torch
torch.set_num_threads(1)
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.build import build_group
from torchrl_tg.training.build import from_config
S = spec["S"]
cfg = compose_config(spec["overrides"])  # seed_configs.group_overrides
with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
    if S == 1:
        trainer, _ = from_config(cfg, tmp)
        step = trainer.step
    else:
        group, _, _ = build_group(cfg, tmp)
        step = group.step
    step()  # warm-up batch, not timed
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() != "step":
            break
        c, w = time.process_time(), time.perf_counter()
        step()
        print(json.dumps({"cpu_s": time.process_time() - c, "wall_s": time.perf_counter() - w}), flush=True)
"""


class _Child:
    def __init__(self, spec: dict) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(spec)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=spec["root"])
        self.S = spec["S"]

    def wait_ready(self) -> None:
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"child S={self.S} did not start (exit {self.proc.poll()}): {line!r}")

    def step(self) -> dict:
        self.proc.stdin.write("step\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"child S={self.S} died (exit {self.proc.wait()})")
        return json.loads(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)


def measure_pair(spec: dict, S: int, reps: int) -> dict:
    """One fresh single-seed process and one fresh S-seed process, ``reps`` turns each."""
    def child(n: int) -> _Child:
        return _Child({**spec, "S": n, "overrides": group_overrides(
            spec["env"], spec["algo"], spec["frames_per_batch"], batches=reps + 2, num_seeds=n)})

    single, group = child(1), child(S)
    try:
        single.wait_ready()
        group.wait_ready()
        fpb = spec["frames_per_batch"]
        single_fps, group_fps = [], []
        for r in range(reps):
            order = (single, group) if r % 2 == 0 else (group, single)
            out = {c.S: c.step() for c in order}
            single_fps.append(fpb / out[1]["cpu_s"])
            group_fps.append(S * fpb / out[S]["cpu_s"])
    finally:
        single.close()
        group.close()
    ratios = [g / s for g, s in zip(group_fps, single_fps)]
    return {"single_fps_per_core": [round(x, 1) for x in single_fps],
            "group_fps_per_core": [round(x, 1) for x in group_fps],
            "ratios": [round(x, 3) for x in ratios], "median_ratio": round(statistics.median(ratios), 3)}


def summarize(pairs: list[dict], S: int, *, boot: int = 2000) -> dict:
    """The median of all repetitions' ratios with a 95% hierarchical bootstrap interval (pairs
    resampled, then each chosen pair's repetitions: repetitions of one process pair are not
    independent), and the ratio of aggregate rates (all frames over all CPU seconds)."""
    import random

    ratios = [r for pr in pairs for r in pr["ratios"]]
    rng = random.Random(0)
    medians = []
    for _ in range(boot):
        sample = []
        for pr in rng.choices(pairs, k=len(pairs)):
            sample += rng.choices(pr["ratios"], k=len(pr["ratios"]))
        medians.append(statistics.median(sample))
    medians.sort()
    # frames over CPU seconds, summed over every repetition (each rep: 1 or S batches of equal frames)
    single_s = sum(1 / f for pr in pairs for f in pr["single_fps_per_core"])
    group_s = sum(S / f for pr in pairs for f in pr["group_fps_per_core"])
    return {"median_ratio": round(statistics.median(ratios), 3),
            "median_ratio_ci95": [round(medians[int(0.025 * boot)], 3), round(medians[int(0.975 * boot) - 1], 3)],
            "aggregate_ratio": round(S * single_s / group_s, 3),
            "pair_medians": [pr["median_ratio"] for pr in pairs],
            "min_ratio": min(ratios), "max_ratio": max(ratios)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("algo")
    p.add_argument("env")
    p.add_argument("seeds", type=int, nargs="+", help="group sizes S (> 1)")
    p.add_argument("--pairs", type=int, default=3, help="fresh process pairs per S")
    p.add_argument("--reps", type=int, default=6, help="timed batches per process (after one warm-up)")
    p.add_argument("--frames-per-batch", type=int, default=2048)
    p.add_argument("--root", default=str(ROOT), help="the checkout whose torchrl_tg the children import")
    p.add_argument("--out", default=None, help="append the JSON lines to this file")
    p.add_argument("--summarize", metavar="FILE", default=None,
                   help="only print the summaries of an earlier run's JSON-lines file")
    a = p.parse_args(argv)
    if a.summarize:
        resummarize(a.summarize)
        return
    if any(S < 2 for S in a.seeds):
        p.error("group sizes S must be > 1")
    spec = {"root": str(Path(a.root).resolve()), "env": a.env, "algo": a.algo,
            "frames_per_batch": a.frames_per_batch}

    def emit(d: dict) -> None:
        line = json.dumps(d)
        print(line, flush=True)
        if a.out:
            with open(a.out, "a") as f:
                f.write(line + "\n")

    for S in a.seeds:
        pairs = []
        for i in range(a.pairs):
            pair = measure_pair(spec, S, a.reps)
            pairs.append(pair)
            emit({"env": a.env, "algo": a.algo, "S": S, "pair": i, **pair})
        emit({"env": a.env, "algo": a.algo, "S": S, "summary": True, "pairs": a.pairs, "reps": a.reps,
              **summarize(pairs, S)})


def resummarize(path: str) -> None:
    """Prints the summary lines of a JSON-lines file again, from its pair lines (``--summarize``)."""
    groups: dict[tuple, list[dict]] = {}
    for line in Path(path).read_text().splitlines():
        d = json.loads(line)
        if not d.get("summary"):
            groups.setdefault((d["env"], d["algo"], d["S"]), []).append(d)
    for (env, algo, S), pairs in groups.items():
        print(json.dumps({"env": env, "algo": algo, "S": S, "summary": True, "pairs": len(pairs),
                          "reps": len(pairs[0]["ratios"]), **summarize(pairs, S)}))


if __name__ == "__main__":
    main()
