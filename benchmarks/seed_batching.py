"""Seed-vectorised training: aggregate frames/s per core for S seeds in one process.

Every measurement is a fresh subprocess with one torch thread (one core), run interleaved with the
others repetition by repetition (group S=1,4,8,16, SB3, raw stepping, group S=1, ...), and timed
*differentially*: the first batch (start-up, vmap tracing, warm caches) is excluded, the remaining
``--batches`` are timed. Per configuration:

- ``group``: ``num_seeds=S`` (``torchrl_tg.training.seeds``): aggregate frames/s = S x frames per
  seed / time, on one core; S=1 is the plain single run;
- ``separate``: S separate single-seed processes, one per core, give S=1's frames/s per core
  whatever S is (they share nothing), so the ratio group/S=1 is the gain per core;
- ``sb3``: Stable-Baselines3 PPO (CleanRL/SB3 defaults: 2,048 steps, 64-sample minibatches,
  10 epochs), if ``stable_baselines3`` imports (``pip install stable-baselines3``);
- ``raw``: ``S x num_envs`` gymnasium envs stepped with random actions (the limit of collection);
- the split of a group batch into collection and update time (where the time goes), and peak RSS
  per seed (``ru_maxrss``; the marginal cost of one more seed is ``(RSS_S - RSS_1) / (S - 1)``).

    python benchmarks/seed_batching.py --envs hopper,halfcheetah --algos ppo,tg_ppo \
        --seeds 1,4,8,16 --batches 2 --reps 3 --out docs/results/seed_batching

(``--baseline-root DIR`` also measures another checkout's group runs, e.g. the previous commit's from
``git archive <rev> | tar -x -C DIR``, interleaved with this one's at ``--baseline-seeds``, for a
before/after ratio) writes ``results.json`` and ``results.md`` (the machine's load is recorded with them: on a shared
machine the absolute numbers are low and the ratios are what carries over).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from seed_configs import group_overrides

ROOT = Path(__file__).resolve().parents[1]
ENV_IDS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "cartpole": "CartPole-v1"}

_CHILD_TRAIN = r"""
import json, resource, sys, tempfile, time, warnings, contextlib, io
warnings.filterwarnings("ignore")
import torch
spec = json.loads(sys.argv[1])
sys.path.insert(0, spec["root"])
from torchrl_tg.training.config import compose_config
from torchrl_tg.training.build import build_group
from torchrl_tg.training.build import from_config
S, batches, fpb = spec["S"], spec["batches"], spec["frames_per_batch"]
cfg = compose_config(spec["overrides"])  # seed_configs.group_overrides
with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
    if S == 1:
        trainer, _ = from_config(cfg, tmp)
        step = lambda: [trainer.step()]
    else:
        group, _, _ = build_group(cfg, tmp)
        step = group.step
    step()  # warm-up batch, not timed
    collect = update = 0.0
    cpu0 = time.process_time()
    start = time.perf_counter()
    for _ in range(batches):
        m = step()[0]
        collect += m["time/collect"]
        update += m["time/update"]
    elapsed = time.perf_counter() - start
    cpu = time.process_time() - cpu0
rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
import torchrl_tg
print(json.dumps({"seconds": elapsed, "cpu_seconds": cpu, "frames": S * fpb * batches, "collect_s": collect,
                  "update_s": update, "rss_mb": rss_mb, "code": torchrl_tg.__file__}))
"""

_CHILD_RAW = r"""
import json, sys, time
import gymnasium as gym, numpy as np
spec = json.loads(sys.argv[1])
n, steps = spec["n_envs"], spec["steps"]
envs = [gym.make(spec["env_id"]) for _ in range(n)]
for i, e in enumerate(envs):
    e.reset(seed=i)
rng = np.random.default_rng(0)
acts = [[e.action_space.sample() for _ in range(64)] for e in envs]
cpu0 = time.process_time()
start = time.perf_counter()
for t in range(steps):
    for i, e in enumerate(envs):
        _, _, term, trunc, _ = e.step(acts[i][t % 64])
        if term or trunc:
            e.reset()
elapsed = time.perf_counter() - start
print(json.dumps({"seconds": elapsed, "cpu_seconds": time.process_time() - cpu0, "frames": n * steps}))
"""

_CHILD_SB3 = r"""
import json, resource, sys, time, warnings
warnings.filterwarnings("ignore")
import torch
torch.set_num_threads(1)
spec = json.loads(sys.argv[1])
from stable_baselines3 import PPO
fpb, batches = spec["frames_per_batch"], spec["batches"]
model = PPO("MlpPolicy", spec["env_id"], n_steps=fpb, batch_size=64, n_epochs=10, device="cpu",
            verbose=0, seed=0)
model.learn(fpb)  # warm-up batch
cpu0 = time.process_time()
start = time.perf_counter()
model.learn(fpb * batches, reset_num_timesteps=False)
elapsed = time.perf_counter() - start
print(json.dumps({"seconds": elapsed, "cpu_seconds": time.process_time() - cpu0, "frames": fpb * batches,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _child(code: str, spec: dict, timeout: float) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], capture_output=True, text=True,
                         env=env, timeout=timeout, cwd=str(ROOT))
    if out.returncode != 0:
        raise RuntimeError(f"child failed ({spec}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _has_sb3() -> bool:
    out = subprocess.run([sys.executable, "-c", "import stable_baselines3"], capture_output=True)
    return out.returncode == 0


def _machine() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()}
    try:
        info["loadavg"] = list(os.getloadavg())
        ps = subprocess.run(["ps", "-eo", "pcpu,args", "--sort=-pcpu"], capture_output=True, text=True).stdout
        busy = [line.strip()[:140] for line in ps.splitlines()[1:] if line.strip() and float(line.split()[0]) > 10]
        info["busy_processes"] = busy[:12]
    except (OSError, ValueError):
        pass
    import torch

    info["torch"] = torch.__version__
    return info


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", default="hopper,halfcheetah")
    p.add_argument("--algos", default="ppo,tg_ppo")
    p.add_argument("--seeds", default="1,4,8,16")
    p.add_argument("--batches", type=int, default=2, help="timed batches per measurement (after one warm-up)")
    p.add_argument("--frames-per-batch", type=int, default=2048)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--no-sb3", action="store_true")
    p.add_argument("--raw-steps", type=int, default=2000, help="steps per env of the raw-stepping measurement")
    p.add_argument("--timeout", type=float, default=3600)
    p.add_argument("--out", default=None, help="folder for results.json and results.md")
    p.add_argument("--baseline-root", default=None,
                   help="another checkout (e.g. `git archive <rev> | tar -x -C DIR`): its group runs are measured "
                        "interleaved with this one's, for a before/after ratio")
    p.add_argument("--baseline-seeds", default="1,8", help="the S values measured with --baseline-root")
    p.add_argument("--from-partial", action="store_true",
                   help="write results.json/.md from <out>/partial.json (an interrupted run) and exit")
    p.add_argument("--rerender", action="store_true",
                   help="recompute results.json's rows and results.md from its samples (same machine record) and exit")
    args = p.parse_args(argv)
    if args.from_partial:
        part = json.loads((Path(args.out) / "partial.json").read_text())
        saved = argparse.Namespace(**{**part["args"], "out": args.out})
        return _finish(saved, part["machine_before"], part["samples"], any(k.startswith("sb3/") for k in part["samples"]))
    if args.rerender:
        done = json.loads((Path(args.out) / "results.json").read_text())
        saved = argparse.Namespace(**{**done["args"], "out": args.out})
        return _finish(saved, done["machine_before"], done["samples"], done["sb3"],
                       after=done["machine_after"], finished=done.get("finished"))
    envs, algos = args.envs.split(","), args.algos.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    base_seeds = [int(s) for s in args.baseline_seeds.split(",")]
    sb3 = not args.no_sb3 and _has_sb3()
    before = _machine()
    jobs = []
    for env in envs:
        for S in seeds:
            jobs.append(("raw", env, "-", S))
        if sb3:
            jobs.append(("sb3", env, "ppo", 1))
        for algo in algos:
            for S in seeds:
                jobs.append(("group", env, algo, S))
                if args.baseline_root and S in base_seeds:
                    jobs.append(("base", env, algo, S))
    samples: dict[str, list[dict]] = {}
    partial = Path(args.out) / "partial.json" if args.out else None
    for rep in range(args.reps):
        for kind, env, algo, S in jobs:  # interleaved: every configuration once per repetition
            key = f"{kind}/{env}/{algo}/S={S}"
            if kind in ("group", "base"):
                root = ROOT if kind == "group" else Path(args.baseline_root).resolve()
                spec = {"root": str(root), "S": S, "batches": args.batches, "frames_per_batch": args.frames_per_batch,
                        "overrides": group_overrides(env, algo, args.frames_per_batch, batches=args.batches + 1,
                                                     num_seeds=S)}
                r = _child(_CHILD_TRAIN, spec, args.timeout)
            elif kind == "sb3":
                r = _child(_CHILD_SB3, {"env_id": ENV_IDS[env], "frames_per_batch": args.frames_per_batch,
                                        "batches": args.batches}, args.timeout)
            else:
                r = _child(_CHILD_RAW, {"env_id": ENV_IDS[env], "n_envs": S, "steps": args.raw_steps}, args.timeout)
            r["fps"] = r["frames"] / r["cpu_seconds"]  # per core: frames per CPU-second of the process
            r["wall_fps"] = r["frames"] / r["seconds"]
            samples.setdefault(key, []).append(r)
            print(f"rep {rep}: {key}: {r['fps']:.0f} frames per CPU-second ({r['wall_fps']:.0f} wall)",
                  file=sys.stderr, flush=True)
            if partial is not None:  # an interrupted run keeps what it measured
                partial.parent.mkdir(parents=True, exist_ok=True)
                partial.write_text(json.dumps({"args": vars(args), "machine_before": before, "samples": samples},
                                              indent=1))
    return _finish(args, before, samples, sb3)


def _finish(args: argparse.Namespace, before: dict, samples: dict, sb3: bool, *,
            after: dict | None = None, finished: str | None = None) -> dict:
    """Medians, rows, JSON and Markdown from the samples (also used by ``--from-partial``)."""
    envs, algos = args.envs.split(","), args.algos.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    after = _machine() if after is None else after
    med = {k: {f: statistics.median(x[f] for x in v) for f in v[0] if f != "code"} for k, v in samples.items()}
    rows = []
    for env in envs:
        for algo in algos:
            if f"group/{env}/{algo}/S=1" not in med:
                continue
            one = med[f"group/{env}/{algo}/S=1"]
            for S in seeds:
                if f"group/{env}/{algo}/S={S}" not in med:
                    continue  # an interrupted run
                g = med[f"group/{env}/{algo}/S={S}"]
                raw = med[f"raw/{env}/-/S={S}"]
                # the same ratio per repetition (S=1 and S measured minutes apart, not a run apart)
                per_rep = [a["fps"] / b["fps"] for a, b in zip(samples[f"group/{env}/{algo}/S={S}"],
                                                               samples[f"group/{env}/{algo}/S=1"])]
                rows.append({
                    "env": env, "algo": algo, "S": S, "fps_per_core": g["fps"], "speedup_vs_separate": g["fps"] / one["fps"],
                    "speedup_per_repetition": per_rep, "speedup_per_repetition_median": statistics.median(per_rep),
                    "wall_fps": g["wall_fps"],
                    "collect_share": g["collect_s"] / (g["collect_s"] + g["update_s"]),
                    "collect_fps": g["frames"] / g["collect_s"] * g["seconds"] / g["cpu_seconds"],
                    "raw_step_fps": raw["fps"],
                    "rss_mb_per_seed": g["rss_mb"] / S,
                    "marginal_mb_per_seed": (g["rss_mb"] - one["rss_mb"]) / (S - 1) if S > 1 else None,
                    "sb3_fps": med[f"sb3/{env}/ppo/S=1"]["fps"] if sb3 and algo == "ppo" else None,
                })
                base = med.get(f"base/{env}/{algo}/S={S}")
                if base is not None:  # before/after, measured interleaved (a ratio per repetition)
                    pairs = zip(samples[f"group/{env}/{algo}/S={S}"], samples[f"base/{env}/{algo}/S={S}"])
                    rows[-1]["baseline_fps"] = base["fps"]
                    rows[-1]["x_baseline"] = statistics.median(a["fps"] / b["fps"] for a, b in pairs)
    partial = Path(args.out) / "partial.json" if args.out else None
    result = {"args": vars(args), "machine_before": before, "machine_after": after, "rows": rows,
              "samples": samples, "sb3": sb3,
              "finished": finished or time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
    md = _markdown(result)
    print(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "results.json").write_text(json.dumps(result, indent=2))
        (out / "results.md").write_text(md)
        if partial is not None:
            partial.unlink(missing_ok=True)
    return result


def _markdown(result: dict) -> str:
    a = result["args"]
    lines = [
        f"Seed batching, {a['batches']} timed batches of {a['frames_per_batch']} frames per seed after one "
        f"warm-up, median of {a['reps']} interleaved repetitions, one torch thread per process "
        f"(load average before/after: {result['machine_before'].get('loadavg')} / "
        f"{result['machine_after'].get('loadavg')} on {result['machine_before'].get('cpus')} CPUs).",
        "",
        "Rates are frames per CPU-second of the process (= frames/s per core: each process runs one torch",
        "thread); 'wall' is frames per wall-clock second on the shared machine. 'collection frames/s' is",
        "the collection phase alone (CPU-time corrected), 'raw stepping' the gymnasium envs alone.",
        "",
        "'x separate processes' is the ratio of the medians; 'per repetition' the median of each repetition's",
        "ratio (S=1 and S measured minutes apart, in the same repetition).",
        "",
        "| env | algo | S | aggregate frames/s per core | x separate processes | per repetition | wall frames/s | "
        "collection share | collection frames/s | raw stepping frames/s | RSS MB per seed | marginal MB per seed | "
        "SB3 PPO frames/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        marg = f"{r['marginal_mb_per_seed']:.0f}" if r["marginal_mb_per_seed"] is not None else "-"
        sb3 = f"{r['sb3_fps']:.0f}" if r["sb3_fps"] is not None else "-"
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['S']} | {r['fps_per_core']:.0f} | {r['speedup_vs_separate']:.2f} | "
            f"{r['speedup_per_repetition_median']:.2f} | {r['wall_fps']:.0f} | "
            f"{r['collect_share']:.0%} | {r['collect_fps']:.0f} | {r['raw_step_fps']:.0f} | "
            f"{r['rss_mb_per_seed']:.0f} | {marg} | {sb3} |"
        )
    based = [r for r in result["rows"] if r.get("baseline_fps") is not None]
    if based:
        lines += ["", f"Against the baseline checkout ({a.get('baseline_root')}), measured interleaved:", "",
                  "| env | algo | S | this code frames/s per core | baseline frames/s per core | this / baseline |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['env']} | {r['algo']} | {r['S']} | {r['fps_per_core']:.0f} | {r['baseline_fps']:.0f} | "
                  f"{r['x_baseline']:.2f} |" for r in based]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
